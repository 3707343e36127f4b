//! depthpilot
