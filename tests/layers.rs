//! The layers of docs/ARCHITECTURE.md, checked: a module of `src/` may name (`crate::x`) only
//! the modules of the layers below it. The upward references that exist today are listed one by
//! one in `KNOWN` (each a cycle docs/ARCHITECTURE.md names, to be removed); a new one fails, and
//! so does an entry of `KNOWN` that no longer occurs, so the list can only shrink.

use std::collections::BTreeSet;
use std::path::Path;

/// Each top-level module of `src/` and its layer (0 = the bottom).
const LAYERS: &[(&str, u32)] = &[
    ("bounded", 0),
    ("console", 0),
    ("sha256", 0),
    ("signal", 0),
    ("config", 1),
    ("env", 2),
    ("nn", 3),
    ("gpu", 4),
    ("policy", 5),
    ("report", 6),
    ("eval", 7),
    ("view", 7),
    ("train", 8),
    ("sweep", 8),
    ("budget", 9),
    ("bench", 9),
    ("api", 10),
];

/// Upward references of today: (file, the module it names). Each is a cycle to break.
const KNOWN: &[(&str, &str)] = &[
    // config <-> env / train: derived-size checks that belong beside what they check.
    ("config.rs", "env"),
    ("config.rs", "train"),
    // config -> budget: validation checks an evaluation's memory estimate.
    ("config.rs", "budget"),
    // report <-> eval: the attention figure runs an episode.
    ("report/attention.rs", "eval"),
    // nn <-> report: `nn dump` writes a run directory.
    ("nn/dump.rs", "report"),
];

fn layer(m: &str) -> Option<u32> {
    LAYERS.iter().find(|(n, _)| *n == m).map(|&(_, l)| l)
}

fn rust_files(dir: &Path, out: &mut Vec<std::path::PathBuf>) {
    for e in std::fs::read_dir(dir).unwrap() {
        let p = e.unwrap().path();
        if p.is_dir() {
            rust_files(&p, out);
        } else if p.extension().is_some_and(|x| x == "rs") {
            out.push(p);
        }
    }
}

/// The `crate::x` names of a source text outside comments.
fn names(src: &str) -> BTreeSet<String> {
    let mut out = BTreeSet::new();
    for line in src.lines() {
        let code = line.split("//").next().unwrap_or("");
        let mut rest = code;
        while let Some(i) = rest.find("crate::") {
            rest = &rest[i + "crate::".len()..];
            let name: String = rest
                .chars()
                .take_while(|c| c.is_alphanumeric() || *c == '_')
                .collect();
            out.insert(name);
        }
    }
    out
}

#[test]
fn modules_name_only_the_layers_below_them() {
    let src = Path::new(env!("CARGO_MANIFEST_DIR")).join("src");
    let mut files = Vec::new();
    rust_files(&src, &mut files);
    let mut found = BTreeSet::new();
    let mut bad = Vec::new();
    for f in &files {
        let rel = f
            .strip_prefix(&src)
            .unwrap()
            .to_string_lossy()
            .replace('\\', "/");
        let top = rel.split('/').next().unwrap().trim_end_matches(".rs");
        if top == "lib" || top == "main" {
            continue;
        }
        let me = layer(top).unwrap_or_else(|| panic!("{rel}: module `{top}` has no layer"));
        for n in names(&std::fs::read_to_string(f).unwrap()) {
            let Some(them) = layer(&n) else { continue };
            if n == top || them < me {
                continue;
            }
            if KNOWN.contains(&(rel.as_str(), n.as_str())) {
                found.insert((rel.clone(), n));
            } else {
                bad.push(format!(
                    "{rel} (layer {me}) names crate::{n} (layer {them})"
                ));
            }
        }
    }
    assert!(bad.is_empty(), "upward references:\n{}", bad.join("\n"));
    for (f, n) in KNOWN {
        assert!(
            found.contains(&(f.to_string(), n.to_string())),
            "{f} no longer names crate::{n}: remove it from KNOWN and docs/ARCHITECTURE.md"
        );
    }
}

#[test]
fn the_name_scan_skips_comments() {
    let n =
        names("use crate::env::X; // crate::train\n/// [`crate::gpu`]\nlet a = crate::nn::f();");
    assert_eq!(n, BTreeSet::from(["env".to_string(), "nn".to_string()]));
}
