//! The hand-made malformed corpus (tests/data/bad, see its README.md): each file gives
//! a clean error naming the file and the problem, through its format's reader and
//! through `read_cloud`.
#![allow(clippy::unwrap_used, clippy::expect_used, clippy::panic)] // test code: a failure is the report

use flow_plugins::io::{self, pcd, ply, xyz};
use std::path::Path;

fn corpus() -> Vec<(String, String)> {
    let dir = Path::new(concat!(env!("CARGO_MANIFEST_DIR"), "/tests/data/bad"));
    let readme = std::fs::read_to_string(dir.join("README.md")).unwrap();
    readme
        .lines()
        .filter(|l| l.starts_with("| ") && !l.starts_with("| file"))
        .filter_map(|l| {
            let cells: Vec<&str> = l.split(" | ").collect();
            let file = cells.first()?.trim_start_matches("| ").to_string();
            let msg = cells.get(2)?.trim_end_matches(" |").trim();
            let msg = msg.trim_start_matches('`').trim_end_matches('`').trim();
            Some((file, msg.to_string()))
        })
        .collect()
}

#[test]
fn every_malformed_file_gives_a_clean_named_error() {
    let dir = Path::new(concat!(env!("CARGO_MANIFEST_DIR"), "/tests/data/bad"));
    let table = corpus();
    let on_disk = std::fs::read_dir(dir).unwrap().count() - 1; // minus README.md
    assert_eq!(
        table.len(),
        on_disk,
        "every file in the corpus is documented"
    );
    for (file, want) in table {
        let path = dir.join(&file);
        let result = match path.extension().and_then(|e| e.to_str()) {
            Some("pcd") => pcd::read_pcd(&path),
            Some("ply") => ply::read_ply(&path),
            _ => xyz::read_xyz(&path),
        };
        let msg = match result {
            Ok(_) => panic!("{file}: read without error"),
            Err(e) => e.to_string(),
        };
        assert!(
            msg.contains(&want),
            "{file}: `{msg}` does not contain `{want}`"
        );
        assert!(
            msg.contains(&file),
            "{file}: `{msg}` does not name the file"
        );
        assert!(
            io::read_cloud(&path).is_err(),
            "{file}: read_cloud accepted it"
        );
    }
}

#[test]
fn errors_give_the_line_or_byte() {
    let dir = Path::new(concat!(env!("CARGO_MANIFEST_DIR"), "/tests/data/bad"));
    let e = pcd::read_pcd(&dir.join("non_numeric_ascii.pcd"))
        .unwrap_err()
        .to_string();
    assert!(e.contains(": line 13:"), "{e}");
    let e = pcd::read_pcd(&dir.join("truncated_binary.pcd"))
        .unwrap_err()
        .to_string();
    assert!(
        e.contains(": byte ") && e.contains("needs 1200 bytes"),
        "{e}"
    );
    let e = pcd::read_pcd(&dir.join("size_fields_mismatch.pcd"))
        .unwrap_err()
        .to_string();
    assert!(e.contains(": line 4:"), "{e}");
}
