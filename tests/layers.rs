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

/// Every Rust file of `src/`: its path relative to `src/` (with `/`) and its text.
fn src_files() -> Vec<(String, String)> {
    let root = Path::new(env!("CARGO_MANIFEST_DIR")).join("src");
    let mut files = Vec::new();
    rust_files(&root, &mut files);
    files
        .iter()
        .map(|f| {
            let rel = f.strip_prefix(&root).unwrap().to_string_lossy();
            (rel.replace('\\', "/"), std::fs::read_to_string(f).unwrap())
        })
        .collect()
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
    let mut found = BTreeSet::new();
    let mut bad = Vec::new();
    for (rel, text) in src_files() {
        let top = rel.split('/').next().unwrap().trim_end_matches(".rs");
        if top == "lib" || top == "main" {
            continue;
        }
        let me = layer(top).unwrap_or_else(|| panic!("{rel}: module `{top}` has no layer"));
        for n in names(&text) {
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

/// The longest a function of `src/` may be (lines from `fn` to its closing brace), the house
/// rule of docs/ARCHITECTURE.md.
const MAX_FN_LINES: usize = 120;

/// Functions longer than [`MAX_FN_LINES`] today: (file, function). Each is to be split; a new
/// one fails, and so does an entry that is no longer too long, so the list can only shrink.
const KNOWN_LONG: &[(&str, &str)] = &[
    // The CPU backward of one chunk, `#[inline(always)]` in the learner's hottest loop: split
    // only with a paired benchmark (docs/PERF.md) beside the golden test.
    ("nn/model.rs", "chunk_backward"),
];

/// Each function of a source text: (name, lines from its `fn` line to its closing brace).
/// Braces are counted outside comments, and outside string and char literals on one line
/// (a literal spanning lines holds balanced format braces).
fn functions(src: &str) -> Vec<(String, usize)> {
    let lines: Vec<&str> = src.lines().collect();
    let code: Vec<String> = lines.iter().map(|l| code_of(l)).collect();
    let mut out = Vec::new();
    for (i, l) in code.iter().enumerate() {
        let Some(name) = fn_name(l) else { continue };
        let (mut depth, mut started) = (0i64, false);
        for (j, c) in code.iter().enumerate().skip(i) {
            if !started && j > i && c.trim_end().ends_with(';') && !c.contains('{') {
                break; // a declaration without a body (a trait's)
            }
            for ch in c.chars() {
                match ch {
                    '{' => (depth, started) = (depth + 1, true),
                    '}' => depth -= 1,
                    _ => {}
                }
            }
            if started && depth == 0 {
                out.push((name.clone(), j - i + 1));
                break;
            }
            if !started && c.trim_end().ends_with(';') {
                break;
            }
        }
    }
    out
}

/// The name of the function a line declares, if it does.
fn fn_name(line: &str) -> Option<String> {
    let mut words = line.split_whitespace().peekable();
    while let Some(w) = words.next() {
        match w {
            "pub" | "const" | "async" | "unsafe" | "extern" | "default" => continue,
            w if w.starts_with("pub(") => continue,
            "fn" => {
                let n = words.next()?;
                let end = n
                    .find(|c: char| !(c.is_alphanumeric() || c == '_'))
                    .unwrap_or(n.len());
                return (end > 0).then(|| n[..end].to_string());
            }
            _ => return None,
        }
    }
    None
}

/// A line without its `//` comment and with its string and brace char literals emptied.
fn code_of(line: &str) -> String {
    let line = line.replace("'{'", "' '").replace("'}'", "' '");
    let (mut out, mut in_str, mut esc) = (String::new(), false, false);
    let mut chars = line.chars().peekable();
    while let Some(c) = chars.next() {
        if in_str {
            match (esc, c) {
                (true, _) => esc = false,
                (false, '\\') => esc = true,
                (false, '"') => {
                    in_str = false;
                    out.push('"');
                }
                _ => {}
            }
            continue;
        }
        match c {
            '"' => {
                in_str = true;
                out.push('"');
            }
            '/' if chars.peek() == Some(&'/') => break,
            _ => out.push(c),
        }
    }
    out
}

#[test]
fn no_function_is_longer_than_the_house_rule_but_the_known_ones() {
    let (mut bad, mut found) = (Vec::new(), BTreeSet::new());
    for (rel, text) in src_files() {
        for (name, len) in functions(&text) {
            if len <= MAX_FN_LINES {
                continue;
            }
            if KNOWN_LONG.contains(&(rel.as_str(), name.as_str())) {
                found.insert((rel.clone(), name));
            } else {
                bad.push(format!(
                    "{rel}: fn {name} has {len} lines (at most {MAX_FN_LINES})"
                ));
            }
        }
    }
    assert!(bad.is_empty(), "functions too long:\n{}", bad.join("\n"));
    for (f, n) in KNOWN_LONG {
        assert!(
            found.contains(&(f.to_string(), n.to_string())),
            "{f}: fn {n} is no longer over {MAX_FN_LINES} lines: remove it from KNOWN_LONG"
        );
    }
}

#[test]
fn the_function_scan_counts_bodies_not_strings_or_declarations() {
    let src = "fn a() {\n    let s = \"}\";\n    // }\n    let c = '{';\n}\ntrait T {\n    fn b(&self);\n}\npub(crate) fn c<T>(x: T)\nwhere\n    T: Copy,\n{\n    x;\n}\n";
    assert_eq!(
        functions(src),
        vec![("a".to_string(), 5), ("c".to_string(), 6)]
    );
}
