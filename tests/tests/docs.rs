//! Every citation in the code resolves inside the repository: a `§N.M` names a heading of
//! the document it cites (`docs/aria-protocol.md` unless a document's name stands just
//! before it, as in `paper.md §2`), and every Markdown document the code names is in
//! `docs/` or beside the code in its crate (the protocol crate's wire description). The
//! paper's own sections (`paper §III-B`) cite the published paper.
#![allow(missing_docs)]

use std::fs;
use std::path::{Path, PathBuf};

fn root() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR"))
        .parent()
        .expect("the workspace")
        .to_path_buf()
}

/// The source files of the repository (not build output, fuzz corpora or lock files).
fn sources(dir: &Path, out: &mut Vec<PathBuf>) {
    let Ok(entries) = fs::read_dir(dir) else {
        return;
    };
    for e in entries.flatten() {
        let p = e.path();
        let name = e.file_name().to_string_lossy().into_owned();
        if p.is_dir() {
            if !matches!(
                name.as_str(),
                "target" | "corpus" | "artifacts" | "out" | ".git"
            ) {
                sources(&p, out);
            }
        } else if [".rs", ".sh", ".py", ".toml"]
            .iter()
            .any(|x| name.ends_with(x))
            && name != "Cargo.lock"
        {
            out.push(p);
        }
    }
}

/// The section numbers of a document's headings (`## 2. Title` → "2", `### 2.1 T` →
/// "2.1").
fn sections(doc: &str) -> Vec<String> {
    doc.lines()
        .filter_map(|l| l.strip_prefix('#'))
        .map(|l| l.trim_start_matches('#').trim_start())
        .filter_map(|l| {
            let n: String = l
                .chars()
                .take_while(|c| c.is_ascii_digit() || *c == '.')
                .collect();
            let n = n.trim_end_matches('.');
            (!n.is_empty()).then(|| n.to_string())
        })
        .collect()
}

/// The Markdown document's name that ends just before byte `at` of `line`, if any.
fn cited_doc(line: &str, at: usize) -> Option<String> {
    let before = line.get(..at)?.trim_end();
    let stem = before.strip_suffix(".md")?;
    // The name: the run of name characters the stem ends with.
    let start = stem
        .char_indices()
        .rev()
        .find(|&(_, c)| !(c.is_ascii_alphanumeric() || c == '-' || c == '_'))
        .map_or(0, |(i, c)| i + c.len_utf8());
    Some(format!("{}.md", &stem[start..]))
}

/// The source files of the code's folders.
fn repo_sources(root: &Path) -> Vec<PathBuf> {
    let mut files = Vec::new();
    for d in [
        "firmware", "host-sim", "protocol", "tests", "scripts", "fuzz",
    ] {
        sources(&root.join(d), &mut files);
    }
    files
}

#[test]
fn every_section_citation_resolves_to_a_heading_in_docs() {
    let root = root();
    let files = repo_sources(&root);
    assert!(files.len() > 50, "found only {} source files", files.len());
    let mut cited = 0;
    let mut bad = Vec::new();
    for f in &files {
        let text = fs::read_to_string(f).unwrap_or_default();
        for (n, line) in text.lines().enumerate() {
            for (at, _) in line.match_indices('§') {
                let num: String = line[at + '§'.len_utf8()..]
                    .chars()
                    .take_while(|c| c.is_ascii_digit() || *c == '.')
                    .collect();
                let num = num.trim_end_matches('.');
                if num.is_empty() {
                    continue; // the paper's own sections (§III-B) or a bare sign
                }
                let doc = cited_doc(line, at).unwrap_or("aria-protocol.md".into());
                let path = root.join("docs").join(&doc);
                let heads = fs::read_to_string(&path).map(|d| sections(&d));
                cited += 1;
                if !heads.is_ok_and(|h| h.iter().any(|s| s == num)) {
                    bad.push(format!(
                        "{}:{}: §{num} has no heading in docs/{doc}",
                        f.strip_prefix(&root).unwrap_or(f).display(),
                        n + 1
                    ));
                }
            }
        }
    }
    assert!(
        cited > 30,
        "only {cited} citations found: is the scan right?"
    );
    assert!(bad.is_empty(), "{}", bad.join("\n"));
}

/// Files the tools write (`bench --out DIR` writes `DIR/bench.md`), not documents.
const WRITTEN: [&str; 2] = ["bench.md", "load.md"];

#[test]
fn every_document_the_code_names_is_in_the_repository() {
    let root = root();
    let files = repo_sources(&root);
    let mut bad = Vec::new();
    for f in &files {
        let text = fs::read_to_string(f).unwrap_or_default();
        for (n, line) in text.lines().enumerate() {
            for (at, _) in line.match_indices(".md") {
                let Some(doc) = cited_doc(line, at + 3) else {
                    continue;
                };
                if doc == ".md"
                    || doc.eq_ignore_ascii_case("README.md")
                    || WRITTEN.contains(&doc.as_str())
                {
                    continue;
                }
                let beside = f
                    .ancestors()
                    .take_while(|a| a.starts_with(&root))
                    .any(|a| a.join(&doc).is_file());
                if !root.join("docs").join(&doc).is_file() && !beside {
                    bad.push(format!(
                        "{}:{}: {doc} is not in docs/",
                        f.strip_prefix(&root).unwrap_or(f).display(),
                        n + 1
                    ));
                }
            }
        }
    }
    assert!(bad.is_empty(), "{}", bad.join("\n"));
}
