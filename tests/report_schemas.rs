//! The JSON the experiments print is documented from its types: the schemas in `docs/` are
//! generated from the report structs (field docs included) and must match them.

use std::path::PathBuf;

use depthpilot::tools::experiment::PaperReport;

fn schema_path() -> PathBuf {
    PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("docs/experiment-paper.schema.json")
}

fn schema() -> String {
    let schema = schemars::schema_for!(PaperReport);
    serde_json::to_string_pretty(&schema).unwrap() + "\n"
}

#[test]
fn the_paper_report_schema_in_docs_is_generated_from_the_types() {
    let committed = std::fs::read_to_string(schema_path()).unwrap_or_default();
    assert!(
        committed == schema(),
        "docs/experiment-paper.schema.json is stale; run: cargo test --test report_schemas -- --ignored regenerate"
    );
}

#[test]
fn the_schema_names_every_table_and_documents_its_fields() {
    let s = schema();
    for key in [
        "table1",
        "table2",
        "table3",
        "table4",
        "calibration",
        "cases",
        "targets",
    ] {
        assert!(s.contains(&format!("\"{key}\"")), "{key}");
    }
    assert!(
        s.contains("Settling time to the 5 % band"),
        "field docs are carried"
    );
}

#[test]
#[ignore]
fn regenerate_schemas() {
    depthpilot::durable::write_atomic(&schema_path(), schema().as_bytes()).unwrap();
}
