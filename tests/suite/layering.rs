//! The rooms of `src/` use only the rooms below them, as docs/architecture.md's layer table
//! says, and the table has no circle.

use std::collections::{BTreeMap, BTreeSet};
use std::path::{Path, PathBuf};

/// The `layers` block of docs/architecture.md: room -> rooms it may use.
fn allowed() -> BTreeMap<String, BTreeSet<String>> {
    let doc = std::fs::read_to_string("docs/architecture.md").expect("docs/architecture.md");
    let block = doc
        .split("```layers\n")
        .nth(1)
        .and_then(|rest| rest.split("```").next())
        .expect("a ```layers block in docs/architecture.md");
    let mut out = BTreeMap::new();
    for line in block.lines().filter(|l| !l.trim().is_empty()) {
        let (room, rest) = line.split_once("->").expect("`room -> deps` lines");
        // `room -> deps | what it is for`; every room may use `base` besides its deps.
        let deps_part = rest.split('|').next().unwrap_or("");
        let deps = deps_part.split_whitespace().map(str::to_string).collect();
        out.insert(room.trim().to_string(), deps);
    }
    out
}

fn rust_files(dir: &Path, out: &mut Vec<PathBuf>) {
    for entry in std::fs::read_dir(dir).expect("read src") {
        let p = entry.expect("dir entry").path();
        if p.is_dir() {
            rust_files(&p, out);
        } else if p.extension().is_some_and(|e| e == "rs") {
            out.push(p);
        }
    }
}

/// Rooms each file's code (comments stripped) refers to through `crate::room` or
/// `use crate::{room, ...}`.
fn used_rooms(text: &str, rooms: &BTreeSet<String>) -> BTreeSet<String> {
    let code: String = text
        .lines()
        .map(|l| match l.find("//") {
            Some(i) => &l[..i],
            None => l,
        })
        .collect::<Vec<_>>()
        .join("\n");
    let mut used = BTreeSet::new();
    let mut rest = code.as_str();
    while let Some(i) = rest.find("crate::") {
        rest = &rest[i + "crate::".len()..];
        let names: Vec<&str> = if let Some(group) = rest.strip_prefix('{') {
            let end = group.find('}').unwrap_or(group.len());
            group[..end]
                .split(',')
                .map(|s| s.trim().split("::").next().unwrap_or(""))
                .collect()
        } else {
            vec![rest
                .split(|c: char| !(c.is_ascii_alphanumeric() || c == '_'))
                .next()
                .unwrap_or("")]
        };
        for n in names {
            if rooms.contains(n) {
                used.insert(n.to_string());
            }
        }
    }
    used
}

#[test]
fn every_room_uses_only_the_rooms_below_it_and_the_doc_says_exactly_which() {
    let allowed = allowed();
    let rooms: BTreeSet<String> = allowed.keys().cloned().collect();
    assert!(
        rooms.contains("base"),
        "the layer table has a line for base"
    );
    let mut files = Vec::new();
    rust_files(Path::new("src"), &mut files);
    let mut used: BTreeMap<String, BTreeSet<String>> = BTreeMap::new();
    let mut violations = Vec::new();
    for f in &files {
        let rel = f.strip_prefix("src").expect("under src");
        let mut comps = rel.components();
        let first = comps.next().expect("a path").as_os_str().to_string_lossy();
        if comps.next().is_none() {
            // lib.rs and main.rs: the crate root and the binary's entry.
            continue;
        }
        let room = first.to_string();
        assert!(
            rooms.contains(&room),
            "src/{room}/ is not in docs/architecture.md's layer table"
        );
        let text = std::fs::read_to_string(f).expect("read source");
        for dep in used_rooms(&text, &rooms) {
            if dep == room {
                continue;
            }
            if dep != "base" && !allowed[&room].contains(&dep) {
                violations.push(format!("{} uses {dep}", f.display()));
            }
            used.entry(room.clone()).or_default().insert(dep);
        }
    }
    assert!(
        violations.is_empty(),
        "imports against the layering:\n{}",
        violations.join("\n")
    );
    for (room, deps) in &allowed {
        let actual = used.get(room).cloned().unwrap_or_default();
        if room == "base" && !actual.is_empty() {
            panic!("base, the bottom layer, uses {actual:?}");
        }
        let unused: Vec<_> = deps.difference(&actual).collect();
        assert!(
            unused.is_empty(),
            "docs/architecture.md lets {room} use {unused:?}, but its code does not: drop them"
        );
    }
}

#[test]
fn the_layer_table_has_no_circle() {
    let allowed = allowed();
    // Kahn's algorithm: repeatedly remove rooms whose allowed rooms are all removed.
    let mut left: BTreeMap<String, BTreeSet<String>> = allowed.clone();
    while !left.is_empty() {
        let ready: Vec<String> = left
            .iter()
            .filter(|(_, deps)| deps.iter().all(|d| !left.contains_key(d)))
            .map(|(r, _)| r.clone())
            .collect();
        assert!(!ready.is_empty(), "circle among {:?}", left.keys());
        for r in ready {
            left.remove(&r);
        }
    }
    for deps in allowed.values() {
        for d in deps {
            assert!(allowed.contains_key(d), "{d} is used but has no line");
            assert_ne!(d, "base", "base is implied on every line: do not list it");
        }
    }
}

#[test]
fn the_scanner_sees_grouped_and_plain_paths_and_ignores_comments() {
    let rooms: BTreeSet<String> = ["a", "b", "c", "d"].iter().map(|s| s.to_string()).collect();
    let text = "use crate::{a::X, b};\nlet y = crate::c::f(); // crate::d::g\n";
    let got = used_rooms(text, &rooms);
    let want: BTreeSet<String> = ["a", "b", "c"].iter().map(|s| s.to_string()).collect();
    assert_eq!(got, want);
}
