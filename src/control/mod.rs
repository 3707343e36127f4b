//! The pure control core: everything here takes time and measurements as arguments.

pub mod augmented;
pub mod controller;
pub mod estimator;
pub mod model;
pub mod mpc;
pub mod qp;
pub mod reference;
pub mod stability;
pub mod thrust;
pub mod weight;
