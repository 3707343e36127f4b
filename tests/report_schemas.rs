//! The JSON the experiments print is documented from its types: the schemas in `docs/` are
//! generated from the report structs (field docs included) and must match them.

use std::path::PathBuf;

use depthpilot::tools::experiment::PaperReport;
use depthpilot::tools::fair::FairReport;

/// The schema of report type `T`, as its file in `docs/` holds it.
fn schema<T: schemars::JsonSchema>() -> String {
    serde_json::to_string_pretty(&schemars::schema_for!(T)).unwrap() + "\n"
}

/// Each report's schema and the file it is generated into.
fn schemas() -> [(&'static str, String); 2] {
    [
        ("docs/experiment-paper.schema.json", schema::<PaperReport>()),
        ("docs/experiment-fair.schema.json", schema::<FairReport>()),
    ]
}

fn path(file: &str) -> PathBuf {
    PathBuf::from(env!("CARGO_MANIFEST_DIR")).join(file)
}

#[test]
fn the_report_schemas_in_docs_are_generated_from_the_types() {
    for (file, schema) in schemas() {
        let committed = std::fs::read_to_string(path(file)).unwrap_or_default();
        assert!(
            committed == schema,
            "{file} is stale; run: cargo test --test report_schemas -- --ignored regenerate"
        );
    }
}

#[test]
fn the_schema_names_every_table_and_documents_its_fields() {
    let s = schema::<PaperReport>();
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
    for (file, schema) in schemas() {
        depthpilot::durable::write_atomic(&path(file), schema.as_bytes()).unwrap();
    }
}
