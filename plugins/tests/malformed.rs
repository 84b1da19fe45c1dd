//! The hand-made malformed corpus (`tests/bad/clouds` at the workspace root, see its
//! README.md): each malformed file gives a clean error naming the file and the problem,
//! through its format's reader and through `read_cloud`.
#![allow(clippy::unwrap_used, clippy::expect_used, clippy::panic)] // test code: a failure is the report

use flow_plugins::io::{self, pcd, ply, xyz};
use std::path::Path;

const DIR: &str = concat!(env!("CARGO_MANIFEST_DIR"), "/../tests/bad/clouds");

/// The rows of the README's table under `heading`: (file, third cell without backticks).
fn table(heading: &str) -> Vec<(String, String)> {
    let readme = std::fs::read_to_string(Path::new(DIR).join("README.md")).unwrap();
    readme
        .split("\n## ")
        .find(|s| s.starts_with(heading))
        .unwrap_or_else(|| panic!("README.md has no `## {heading}`"))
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
    let dir = Path::new(DIR);
    let malformed = table("Malformed files");
    let documented = malformed.len() + table("Degenerate clouds").len();
    let on_disk = std::fs::read_dir(dir).unwrap().count() - 1; // minus README.md
    assert_eq!(
        documented, on_disk,
        "every file in the corpus is documented"
    );
    for (file, want) in malformed {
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
    let dir = Path::new(DIR);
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
