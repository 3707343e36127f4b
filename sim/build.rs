//! Turns `params.toml`, the simulator's one parameter table, into `ParamId`, `PARAM_COUNT` and the
//! static table behind `param_table()` (included by `src/params.rs`). A malformed table fails the
//! build with the parameter's name.

use std::collections::HashSet;
use std::fmt::Write as _;
use std::path::Path;

#[derive(serde::Deserialize)]
#[serde(deny_unknown_fields)]
struct Table {
    param: Vec<Row>,
}

#[derive(serde::Deserialize)]
#[serde(deny_unknown_fields)]
struct Row {
    name: String,
    #[serde(default)]
    kind: Kind,
    #[serde(default)]
    unit: String,
    default: f64,
    range: [f64; 2],
    description: String,
}

#[derive(serde::Deserialize, Default, Debug)]
#[serde(rename_all = "lowercase")]
enum Kind {
    #[default]
    Real32,
    Int32,
}

fn main() {
    println!("cargo:rerun-if-changed=params.toml");
    let text = std::fs::read_to_string("params.toml").expect("sim/params.toml is readable");
    let table: Table = toml::from_str(&text).unwrap_or_else(|e| panic!("sim/params.toml: {e}"));
    let mut names = HashSet::new();
    for row in &table.param {
        let [min, max] = row.range;
        let valid_name = !row.name.is_empty()
            && row.name.len() <= 16
            && row
                .name
                .bytes()
                .all(|b| b.is_ascii_uppercase() || b.is_ascii_digit() || b == b'_');
        assert!(
            valid_name,
            "{}: a MAVLink name of at most 16 of A-Z 0-9 _",
            row.name
        );
        assert!(
            names.insert(row.name.as_str()),
            "{}: declared twice",
            row.name
        );
        assert!(
            min <= row.default && row.default <= max,
            "{}: default outside range",
            row.name
        );
        assert!(!row.description.is_empty(), "{}: no description", row.name);
        if let Kind::Int32 = row.kind {
            let integral = [row.default, min, max].iter().all(|v| v.fract() == 0.0);
            assert!(integral, "{}: an int32 with a fractional value", row.name);
        }
    }
    let mut out = String::new();
    out.push_str("/// Index of a parameter in [`param_table`] (same order).\n");
    out.push_str("#[derive(Debug, Clone, Copy, PartialEq, Eq)]\n");
    out.push_str("#[allow(non_camel_case_types, missing_docs)]\npub enum ParamId {\n");
    for row in &table.param {
        writeln!(out, "    {},", row.name).unwrap();
    }
    out.push_str("}\n\n/// Number of parameters.\n");
    writeln!(
        out,
        "pub const PARAM_COUNT: usize = {};\n",
        table.param.len()
    )
    .unwrap();
    out.push_str("static PARAM_TABLE: &[ParamSpec] = &[\n");
    for row in &table.param {
        // Debug formatting writes Rust literals: escaped strings, floats with a point or exponent.
        writeln!(
            out,
            "    ParamSpec {{ name: {:?}, kind: ParamKind::{:?}, unit: {:?}, default: {:?}, \
             min: {:?}, max: {:?}, description: {:?} }},",
            row.name, row.kind, row.unit, row.default, row.range[0], row.range[1], row.description
        )
        .unwrap();
    }
    out.push_str("];\n");
    let dest = Path::new(&std::env::var("OUT_DIR").unwrap()).join("param_table.rs");
    std::fs::write(dest, out).expect("OUT_DIR is writable");
}
