//! The repository explains itself: every pointer from code, configs and docs into `docs/`
//! names a page and a section that exist, and nothing points at files outside the repository.

use std::path::{Path, PathBuf};

const ROOT: &str = env!("CARGO_MANIFEST_DIR");

/// Every tracked-looking source, config and doc file (not `target/`, `results/` or dot dirs).
fn files(dir: &Path, out: &mut Vec<PathBuf>) {
    for entry in std::fs::read_dir(dir).unwrap() {
        let path = entry.unwrap().path();
        let name = path.file_name().unwrap().to_string_lossy().to_string();
        if path.is_dir() {
            if !(name.starts_with('.') || name == "target" || name == "results" || name == "runs") {
                files(&path, out);
            }
        } else if [".rs", ".toml", ".md", ".py"]
            .iter()
            .any(|e| name.ends_with(e))
        {
            out.push(path);
        }
    }
}

/// The section numbers a page's headers define: `## 3. Title` gives "3", `### 3.5 Title` "3.5".
fn sections(page: &str) -> Vec<String> {
    page.lines()
        .filter(|l| l.starts_with('#'))
        .filter_map(|l| {
            let number = l.trim_start_matches('#').trim_start().split(' ').next()?;
            let number = number.trim_end_matches('.');
            (!number.is_empty() && number.chars().all(|c| c.is_ascii_digit() || c == '.'))
                .then(|| number.to_string())
        })
        .collect()
}

/// `docs/NAME.md` pointers in `text`, with the section number that follows, if any
/// ("docs/algorithms.md Section 3.4", "docs/design.md Sections 3-5" gives its first).
fn pointers(text: &str) -> Vec<(String, Option<String>)> {
    let mut out = Vec::new();
    for (at, _) in text.match_indices("docs/") {
        let rest = &text[at + 5..];
        let Some(end) = rest.find(".md") else {
            continue;
        };
        let name = &rest[..end];
        if name.is_empty() || !name.chars().all(|c| c.is_ascii_lowercase() || c == '-') {
            continue;
        }
        let after = rest[end + 3..].trim_start_matches([' ', '\n', '#', '/']);
        let section = ["Section ", "Sections "].iter().find_map(|p| {
            let digits: String = after
                .strip_prefix(p)?
                .chars()
                .take_while(|c| c.is_ascii_digit() || *c == '.')
                .collect();
            let digits = digits.trim_end_matches('.').to_string();
            (!digits.is_empty()).then_some(digits)
        });
        out.push((name.to_string(), section));
    }
    out
}

#[test]
fn every_pointer_into_docs_names_an_existing_page_and_section() {
    let mut all = Vec::new();
    files(Path::new(ROOT), &mut all);
    let mut checked = 0;
    let mut broken = Vec::new();
    for file in &all {
        let text = std::fs::read_to_string(file).unwrap();
        for (name, section) in pointers(&text) {
            let page = Path::new(ROOT).join("docs").join(format!("{name}.md"));
            let Ok(page_text) = std::fs::read_to_string(&page) else {
                broken.push(format!("{}: docs/{name}.md does not exist", file.display()));
                continue;
            };
            if let Some(section) = section
                && !sections(&page_text).contains(&section)
            {
                broken.push(format!(
                    "{}: docs/{name}.md has no Section {section}",
                    file.display()
                ));
            }
            checked += 1;
        }
    }
    assert!(
        checked > 50,
        "only {checked} pointers found: is the scan broken?"
    );
    assert!(broken.is_empty(), "broken pointers:\n{}", broken.join("\n"));
}

#[test]
fn nothing_points_outside_the_repository() {
    let mut all = Vec::new();
    files(Path::new(ROOT), &mut all);
    let this = Path::new(ROOT).join("tests/docs.rs");
    // The sibling folder the project was started from, and its notes: built from parts, so
    // that this file names no path outside the repository itself.
    let outside = [
        ["..", "shared"].join("/"),
        ["reference", "implementations"].join("-"),
    ];
    let mut bad = Vec::new();
    for file in all.iter().filter(|f| **f != this) {
        let text = std::fs::read_to_string(file).unwrap();
        for (n, line) in text.lines().enumerate() {
            // The specification's own file names without `docs/` are outside any clone.
            let bare = ["algorithms.md", "environments.md", "architecture.md"]
                .iter()
                .any(|f| {
                    line.match_indices(f)
                        .any(|(at, _)| !line[..at].ends_with("docs/"))
                });
            if bare || outside.iter().any(|o| line.contains(o.as_str())) {
                bad.push(format!("{}:{}: {line}", file.display(), n + 1));
            }
        }
    }
    assert!(
        bad.is_empty(),
        "pointers outside the repository:\n{}",
        bad.join("\n")
    );
}

#[test]
fn the_scanner_reads_pointers_and_sections() {
    assert_eq!(
        pointers("see docs/algorithms.md Section 3.4, and docs/design.md\n// Sections 3-5."),
        vec![
            ("algorithms".to_string(), Some("3.4".to_string())),
            ("design".to_string(), Some("3".to_string())),
        ]
    );
    assert_eq!(
        sections("# T\n## 1. One\n### 1.2 Two\n## Plain\n"),
        vec!["1", "1.2"]
    );
}
