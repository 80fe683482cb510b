//! ARCHITECTURE.md against the code: its crate table against `cargo metadata`, the layering rules
//! (pure cores free of OS and transport crates and of I/O in their sources; no iceoryx2 below the
//! shells), and the size rules (functions and files outside tests).

#![allow(clippy::unwrap_used, clippy::expect_used)] // test code: a failed unwrap is a failed test

use serde_json::Value;
use std::collections::{BTreeMap, BTreeSet};
use std::path::{Path, PathBuf};
use std::process::Command;

const ROOT: &str = env!("CARGO_MANIFEST_DIR");

/// Crates a pure core must not reach, even transitively.
const OS_CRATES: [&str; 7] = [
    "iceoryx2",
    "libc",
    "serialport",
    "socketcan",
    "tungstenite",
    "ctrlc",
    "nix",
];

/// What a pure core's sources (outside tests) must not name.
const IO_PATTERNS: [&str; 7] = [
    "std::fs",
    "std::net",
    "std::process",
    "std::thread",
    "std::env",
    "Instant",
    "SystemTime",
];

/// Functions allowed past the size rule, with why: tables, not logic.
const LONG_FUNCTIONS: [(&str, &str); 1] = [("src/paper/mod.rs", "table_rows")];

const MAX_FUNCTION_LINES: usize = 150;
const MAX_FILE_LINES: usize = 1500;

/// One row of ARCHITECTURE.md's crate table.
#[derive(Debug)]
struct Row {
    folder: String,
    kind: String,
    layer: u32,
    depends_on: BTreeSet<String>,
}

fn table() -> BTreeMap<String, Row> {
    let text = std::fs::read_to_string(Path::new(ROOT).join("ARCHITECTURE.md")).unwrap();
    let start = text
        .find("| crate | folder | kind | layer | depends on |")
        .expect("ARCHITECTURE.md has the crate table");
    // The first `code` of each comma-separated item.
    let names = |cell: &str| -> BTreeSet<String> {
        cell.split(',')
            .filter_map(|c| c.split('`').nth(1))
            .filter(|c| c.starts_with("twip-"))
            .map(str::to_string)
            .collect()
    };
    text[start..]
        .lines()
        .skip(2)
        .take_while(|l| l.starts_with('|'))
        .map(|l| {
            let cells: Vec<&str> = l.trim_matches('|').split('|').map(str::trim).collect();
            assert_eq!(cells.len(), 5, "a row of five cells: {l}");
            (
                cells[0].trim_matches('`').to_string(),
                Row {
                    folder: cells[1].trim_matches('`').to_string(),
                    kind: cells[2].to_string(),
                    layer: cells[3].parse().expect("a layer number"),
                    depends_on: names(cells[4]),
                },
            )
        })
        .collect()
}

fn cargo(args: &[&str]) -> String {
    let out = Command::new(env!("CARGO"))
        .args(args)
        .current_dir(ROOT)
        .output()
        .expect("cargo runs");
    assert!(
        out.status.success(),
        "cargo {args:?}: {}",
        String::from_utf8_lossy(&out.stderr)
    );
    String::from_utf8(out.stdout).unwrap()
}

/// Each workspace package: (folder relative to the root, normal dependencies by name; an
/// optional one, behind a feature, as `name?`).
fn packages() -> BTreeMap<String, (String, BTreeSet<String>)> {
    let meta: Value =
        serde_json::from_str(&cargo(&["metadata", "--format-version", "1", "--no-deps", "--offline"])).unwrap();
    let root = Path::new(ROOT).canonicalize().unwrap();
    meta["packages"]
        .as_array()
        .unwrap()
        .iter()
        .map(|p| {
            let manifest = PathBuf::from(p["manifest_path"].as_str().unwrap());
            let dir = manifest.parent().unwrap().canonicalize().unwrap();
            let folder = dir.strip_prefix(&root).unwrap().to_string_lossy().into_owned();
            let deps = p["dependencies"]
                .as_array()
                .unwrap()
                .iter()
                .filter(|d| d["kind"].is_null())
                .map(|d| {
                    let name = d["name"].as_str().unwrap();
                    if d["optional"].as_bool() == Some(true) {
                        format!("{name}?")
                    } else {
                        name.to_string()
                    }
                })
                .collect();
            (
                p["name"].as_str().unwrap().to_string(),
                (if folder.is_empty() { ".".into() } else { folder }, deps),
            )
        })
        .collect()
}

#[test]
fn the_crate_table_is_the_crate_graph() {
    let table = table();
    let packages = packages();
    let ours: BTreeSet<&String> = packages.keys().collect();
    assert_eq!(
        table.keys().collect::<BTreeSet<_>>(),
        ours,
        "ARCHITECTURE.md's crate table lists exactly the workspace's crates"
    );
    for (name, (folder, deps)) in &packages {
        let row = &table[name];
        assert_eq!(&row.folder, folder, "{name}'s folder");
        let workspace_deps: BTreeSet<String> = deps
            .iter()
            .map(|d| d.trim_end_matches('?').to_string())
            .filter(|d| ours.contains(d))
            .collect();
        assert_eq!(row.depends_on, workspace_deps, "{name}'s workspace dependencies");
        for d in &workspace_deps {
            assert!(
                table[d].layer <= row.layer,
                "{name} (layer {}) depends on {d} (layer {}): a crate never depends on a higher layer",
                row.layer,
                table[d].layer
            );
        }
    }
}

#[test]
fn pure_cores_reach_no_os_or_transport_crate() {
    for (name, row) in table().iter().filter(|(_, r)| r.kind == "pure") {
        let tree = cargo(&["tree", "-p", name, "-e", "normal", "--prefix", "none", "--offline"]);
        let reached: BTreeSet<&str> = tree.lines().filter_map(|l| l.split_whitespace().next()).collect();
        for os in OS_CRATES {
            assert!(
                !reached.contains(os),
                "{name} ({}) reaches {os}: a pure core depends on no OS or transport crate",
                row.folder
            );
        }
    }
}

#[test]
fn only_shells_depend_on_iceoryx2_or_ctrlc() {
    let table = table();
    for (name, (_, deps)) in packages() {
        let kind = &table[&name].kind;
        if kind == "shell" || kind == "cli" {
            continue;
        }
        for d in &deps {
            // The payloads' iceoryx2 traits, behind shared-types' `ipc` feature, are the exception.
            if name == "twip-shared-types" && d == "iceoryx2?" {
                continue;
            }
            assert!(
                !(d.starts_with("iceoryx2") || d.trim_end_matches('?') == "ctrlc"),
                "{name} ({kind}) depends on {d}: only the shells talk to other processes"
            );
        }
    }
}

/// The text of a Rust file before its `#[cfg(test)]` module.
fn outside_tests(text: &str) -> &str {
    match text.find("\n#[cfg(test)]\nmod ") {
        Some(i) => &text[..i],
        None => text,
    }
}

fn rust_files(dir: &Path) -> Vec<PathBuf> {
    let mut files = Vec::new();
    let mut stack = vec![dir.to_path_buf()];
    while let Some(d) = stack.pop() {
        for entry in std::fs::read_dir(&d).unwrap() {
            let path = entry.unwrap().path();
            let name = path.file_name().unwrap().to_string_lossy().into_owned();
            if path.is_dir() {
                if !matches!(name.as_str(), "target" | "vendor" | "tests" | ".git") {
                    stack.push(path);
                }
            } else if name.ends_with(".rs") {
                files.push(path);
            }
        }
    }
    files.sort();
    files
}

#[test]
fn pure_core_sources_do_no_io() {
    for (name, row) in table().iter().filter(|(_, r)| r.kind == "pure") {
        for file in rust_files(&Path::new(ROOT).join(&row.folder).join("src")) {
            let text = std::fs::read_to_string(&file).unwrap();
            for (n, line) in outside_tests(&text).lines().enumerate() {
                let code = line.split("//").next().unwrap_or("");
                for p in IO_PATTERNS {
                    assert!(
                        !code.contains(p),
                        "{name}: {}:{} uses {p}: the cores are I/O-free (shells pass the time and move the bytes)",
                        file.display(),
                        n + 1
                    );
                }
            }
        }
    }
}

/// Source text with string and char literals and comments blanked, lines kept.
fn code_only(text: &str) -> String {
    let b: Vec<char> = text.chars().collect();
    let mut out = String::with_capacity(b.len());
    let mut i = 0;
    while i < b.len() {
        let c = b[i];
        let next = b.get(i + 1).copied();
        if c == '/' && next == Some('/') {
            while i < b.len() && b[i] != '\n' {
                i += 1;
            }
        } else if c == '/' && next == Some('*') {
            while i + 1 < b.len() && !(b[i] == '*' && b[i + 1] == '/') {
                if b[i] == '\n' {
                    out.push('\n');
                }
                i += 1;
            }
            i += 2;
        } else if c == 'r' && (next == Some('"') || next == Some('#')) && !b[i.saturating_sub(1)].is_alphanumeric() {
            let mut j = i + 1;
            let mut hashes = 0;
            while b.get(j) == Some(&'#') {
                hashes += 1;
                j += 1;
            }
            if b.get(j) != Some(&'"') {
                out.push(c);
                i += 1;
                continue;
            }
            j += 1;
            loop {
                if j >= b.len() {
                    break;
                }
                if b[j] == '"' && (0..hashes).all(|k| b.get(j + 1 + k) == Some(&'#')) {
                    j += 1 + hashes;
                    break;
                }
                if b[j] == '\n' {
                    out.push('\n');
                }
                j += 1;
            }
            out.push_str("\"\"");
            i = j;
        } else if c == '"' {
            i += 1;
            while i < b.len() && b[i] != '"' {
                if b[i] == '\\' {
                    i += 1;
                }
                if b.get(i) == Some(&'\n') {
                    out.push('\n');
                }
                i += 1;
            }
            out.push_str("\"\"");
            i += 1;
        } else if c == '\''
            && (b.get(i + 2) == Some(&'\'')
                || (next == Some('\\') && b[i..].iter().take(12).skip(2).any(|&x| x == '\'')))
        {
            // A char literal ('x', '\n', '\u{..}'); a lifetime has no closing quote.
            let mut j = i + 1;
            if b[j] == '\\' {
                j += 1;
            }
            j += 1;
            while j < b.len() && b[j] != '\'' {
                j += 1;
            }
            out.push_str("' '");
            i = j + 1;
        } else {
            out.push(c);
            i += 1;
        }
    }
    out
}

/// Every function of `code` longer than the limit: (name, first line, lines).
fn long_functions(code: &str) -> Vec<(String, usize, usize)> {
    let lines: Vec<&str> = code.lines().collect();
    let mut found = Vec::new();
    let mut i = 0;
    while i < lines.len() {
        let t = lines[i].trim_start();
        let t = t
            .strip_prefix("pub ")
            .or_else(|| t.strip_prefix("pub(crate) "))
            .unwrap_or(t);
        let t = t.strip_prefix("const ").unwrap_or(t);
        let t = t.strip_prefix("unsafe ").unwrap_or(t);
        let Some(rest) = t.strip_prefix("fn ") else {
            i += 1;
            continue;
        };
        let name: String = rest.chars().take_while(|c| c.is_alphanumeric() || *c == '_').collect();
        // Braces of the body; brackets of the signature (`[f64; 2]` is no declaration's end).
        let (mut depth, mut brackets, mut opened, mut j) = (0i32, 0i32, false, i);
        'scan: while j < lines.len() {
            for c in lines[j].chars() {
                match c {
                    '{' => {
                        depth += 1;
                        opened = true;
                    }
                    '}' => depth -= 1,
                    '(' | '[' if !opened => brackets += 1,
                    ')' | ']' if !opened => brackets -= 1,
                    ';' if !opened && brackets == 0 => break 'scan,
                    _ => {}
                }
                if opened && depth == 0 {
                    break 'scan;
                }
            }
            j += 1;
        }
        let len = j + 1 - i;
        if opened && len > MAX_FUNCTION_LINES {
            found.push((name, i + 1, len));
        }
        i = if opened { j + 1 } else { i + 1 };
    }
    found
}

#[test]
fn no_function_or_file_is_too_long() {
    let mut too_long = Vec::new();
    for file in rust_files(Path::new(ROOT)) {
        let rel = file.strip_prefix(ROOT).unwrap().to_string_lossy().into_owned();
        let text = std::fs::read_to_string(&file).unwrap();
        let body = outside_tests(&text);
        let n = body.lines().count();
        if n > MAX_FILE_LINES {
            too_long.push(format!("{rel}: {n} lines outside tests (at most {MAX_FILE_LINES})"));
        }
        for (name, line, len) in long_functions(&code_only(body)) {
            if !LONG_FUNCTIONS.contains(&(rel.as_str(), name.as_str())) {
                too_long.push(format!(
                    "{rel}:{line}: fn {name} has {len} lines (at most {MAX_FUNCTION_LINES})"
                ));
            }
        }
    }
    assert!(too_long.is_empty(), "too long:\n{}", too_long.join("\n"));
}

/// The scanner itself: a function is measured from `fn` to its closing brace, braces in strings,
/// chars and comments ignored.
#[test]
fn the_function_scanner_measures_what_it_should() {
    let body = "    let s = \"}}}\";\n    let c = '}';\n    // }\n".repeat(60);
    let code = format!("fn long(a: [u8; 2]) {{\n{body}}}\nfn short() {{ 1 }}\nfn decl();\n");
    let found = long_functions(&code_only(&code));
    assert_eq!(found, vec![("long".to_string(), 1, 182)]);
    let lifetimes = format!(
        "fn borrow<'a>(x: &'a str) -> &'a str {{\n{}    x\n}}\n",
        "    let _ = 1;\n".repeat(160)
    );
    assert_eq!(long_functions(&code_only(&lifetimes)).len(), 1);
}
