//! The layers of `src/lib.rs`, enforced: every `crate::` path in code (comments and doc links
//! aside) points to the module's own layer or one below it.
//!
//! frames, earth, config < mqn < nav < dataset < mavlink, eval (the two top layers do not use
//! each other); the binaries may use anything.

use std::path::{Path, PathBuf};

/// The layer of a top-level module, and the top-level modules it may use besides its own.
fn allowed(top: &str) -> Option<&'static [&'static str]> {
    const BASE: &[&str] = &["frames", "earth", "config"];
    Some(match top {
        "frames" => &[],
        "earth" => &["frames"],
        "config" => &[],
        "mqn" => BASE,
        "nav" => &["frames", "earth", "config", "mqn"],
        "dataset" => &["frames", "earth", "config", "mqn"],
        "mavlink" => &["frames", "earth", "config", "mqn", "nav"],
        "eval" => &["frames", "earth", "config", "mqn", "nav", "dataset"],
        _ => return None,
    })
}

fn rust_files(dir: &Path, out: &mut Vec<PathBuf>) {
    for e in std::fs::read_dir(dir).unwrap() {
        let p = e.unwrap().path();
        if p.is_dir() {
            rust_files(&p, out);
        } else if p.extension().is_some_and(|x| x == "rs") {
            out.push(p);
        }
    }
}

/// `crate::NAME` references in the code of a file (not in comments).
fn crate_refs(text: &str) -> Vec<(usize, String)> {
    let mut refs = Vec::new();
    for (i, line) in text.lines().enumerate() {
        let code = line.split("//").next().unwrap_or("");
        let mut rest = code;
        while let Some(k) = rest.find("crate::") {
            let after = &rest[k + 7..];
            let name: String = after
                .chars()
                .take_while(|c| c.is_ascii_alphanumeric() || *c == '_')
                .collect();
            refs.push((i + 1, name));
            rest = after;
        }
    }
    refs
}

#[test]
fn every_import_points_down_the_layers() {
    let src = Path::new(env!("CARGO_MANIFEST_DIR")).join("src");
    let mut files = Vec::new();
    rust_files(&src, &mut files);
    let mut wrong = Vec::new();
    let mut checked = 0;
    for f in &files {
        let rel = f.strip_prefix(&src).unwrap();
        let first = rel
            .components()
            .next()
            .unwrap()
            .as_os_str()
            .to_string_lossy();
        let top = first.trim_end_matches(".rs").to_string();
        if top == "bin" || top == "lib" {
            continue;
        }
        let Some(ok) = allowed(&top) else {
            wrong.push(format!(
                "{}: a top-level module no layer names",
                rel.display()
            ));
            continue;
        };
        for (line, name) in crate_refs(&std::fs::read_to_string(f).unwrap()) {
            checked += 1;
            if name != top && !ok.contains(&name.as_str()) {
                wrong.push(format!(
                    "{}:{line}: {top} uses crate::{name}",
                    rel.display()
                ));
            }
        }
    }
    assert!(
        checked > 100,
        "only {checked} references found: is the scan broken?"
    );
    assert!(
        wrong.is_empty(),
        "imports against the layers:\n{}",
        wrong.join("\n")
    );
}

#[test]
fn the_scan_sees_code_and_skips_comments() {
    let refs = crate_refs("use crate::nav::ekf; // crate::eval\n/// [`crate::mavlink`]\nlet x = crate::mqn::window::WINDOW;");
    let names: Vec<&str> = refs.iter().map(|(_, n)| n.as_str()).collect();
    assert_eq!(names, ["nav", "mqn"]);
}
