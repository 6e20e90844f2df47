//! Syntax check of udev/99-threadgauge.rules: every rule is a comma-separated list of
//! KEY op "value" with known keys, match operators only on match keys, assignments only on
//! assignable keys, quoted values, octal modes, and the stable names the project documents.
//! When the machine's udevadm has `verify` (systemd >= 254) it is run too.

use std::process::Command;

const RULES: &str = concat!(env!("CARGO_MANIFEST_DIR"), "/udev/99-threadgauge.rules");
const INSTALL: &str = concat!(env!("CARGO_MANIFEST_DIR"), "/udev/install.sh");

#[derive(Debug)]
struct Token {
    key: String,
    attr: Option<String>,
    op: String,
    value: String,
}

const MATCH_ONLY: &[&str] = &[
    "ACTION",
    "DEVPATH",
    "KERNEL",
    "KERNELS",
    "SUBSYSTEM",
    "SUBSYSTEMS",
    "DRIVER",
    "DRIVERS",
    "ATTRS",
    "TAGS",
    "TEST",
    "PROGRAM",
    "RESULT",
    "CONST",
];
const ASSIGN_ONLY: &[&str] = &[
    "OWNER", "GROUP", "MODE", "SECLABEL", "RUN", "LABEL", "GOTO", "IMPORT", "OPTIONS",
];
const BOTH: &[&str] = &["NAME", "SYMLINK", "ATTR", "SYSCTL", "ENV", "TAG"];
const ATTR_REQUIRED: &[&str] = &["ATTR", "ATTRS", "SYSCTL", "ENV", "CONST", "SECLABEL"];
const ATTR_OPTIONAL: &[&str] = &["TEST", "RUN", "IMPORT"];

fn parse_token(s: &str, line: usize) -> Token {
    let s = s.trim();
    let key_end = s
        .find(|c: char| !(c.is_ascii_uppercase() || c == '_'))
        .unwrap_or_else(|| panic!("line {line}: {s:?} has no operator"));
    let key = s[..key_end].to_string();
    let mut rest = &s[key_end..];
    let mut attr = None;
    if let Some(r) = rest.strip_prefix('{') {
        let close = r
            .find('}')
            .unwrap_or_else(|| panic!("line {line}: unclosed {{ in {s:?}"));
        attr = Some(r[..close].to_string());
        rest = &r[close + 1..];
    }
    let op = ["==", "!=", "+=", "-=", ":=", "="]
        .into_iter()
        .find(|op| rest.starts_with(op))
        .unwrap_or_else(|| panic!("line {line}: no operator after {key} in {s:?}"));
    let value = rest[op.len()..].trim();
    assert!(
        value.len() >= 2 && value.starts_with('"') && value.ends_with('"'),
        "line {line}: value of {key} must be double-quoted: {s:?}"
    );
    Token {
        key,
        attr,
        op: op.to_string(),
        value: value[1..value.len() - 1].to_string(),
    }
}

/// Splits on commas outside quotes.
fn split_rule(rule: &str) -> Vec<String> {
    let mut parts = Vec::new();
    let mut cur = String::new();
    let mut quoted = false;
    for c in rule.chars() {
        match c {
            '"' => {
                quoted = !quoted;
                cur.push(c);
            }
            ',' if !quoted => parts.push(std::mem::take(&mut cur)),
            _ => cur.push(c),
        }
    }
    assert!(!quoted, "unbalanced quotes in {rule:?}");
    if !cur.trim().is_empty() {
        parts.push(cur);
    }
    parts
}

fn rules() -> Vec<(usize, Vec<Token>)> {
    let text =
        std::fs::read_to_string(RULES).unwrap_or_else(|e| panic!("cannot read {RULES}: {e}"));
    let mut out = Vec::new();
    let mut pending = String::new();
    let mut start = 0;
    for (i, raw) in text.lines().enumerate() {
        let l = raw.trim_end();
        if pending.is_empty() {
            start = i + 1;
            if l.trim().is_empty() || l.trim_start().starts_with('#') {
                continue;
            }
        }
        if let Some(cont) = l.strip_suffix('\\') {
            pending.push_str(cont);
            continue;
        }
        pending.push_str(l);
        let toks = split_rule(&pending)
            .iter()
            .map(|t| parse_token(t, start))
            .collect();
        out.push((start, toks));
        pending.clear();
    }
    assert!(
        pending.is_empty(),
        "rules file ends inside a continued line"
    );
    out
}

#[test]
fn every_rule_parses_with_known_keys_and_operators() {
    let rules = rules();
    assert!(
        rules.len() >= 3,
        "expected laser and camera rules, got {}",
        rules.len()
    );
    for (line, toks) in &rules {
        let mut matches = 0;
        let mut assigns = 0;
        for t in toks {
            let k = t.key.as_str();
            let known = MATCH_ONLY.contains(&k) || ASSIGN_ONLY.contains(&k) || BOTH.contains(&k);
            assert!(known, "line {line}: unknown key {k}");
            if ATTR_REQUIRED.contains(&k) {
                assert!(t.attr.is_some(), "line {line}: {k} needs {{attribute}}");
            } else if !ATTR_OPTIONAL.contains(&k) {
                assert!(t.attr.is_none(), "line {line}: {k} takes no {{attribute}}");
            }
            let is_match = t.op == "==" || t.op == "!=";
            if is_match {
                assert!(
                    !ASSIGN_ONLY.contains(&k),
                    "line {line}: {k} cannot be matched"
                );
                matches += 1;
            } else {
                assert!(
                    !MATCH_ONLY.contains(&k),
                    "line {line}: {k} cannot be assigned"
                );
                assigns += 1;
            }
            match k {
                "MODE" => assert!(
                    t.value.len() == 4 && t.value.chars().all(|c| ('0'..='7').contains(&c)),
                    "line {line}: MODE {:?} is not 4 octal digits",
                    t.value
                ),
                "GROUP" => assert!(
                    ["dialout", "video", "plugdev"].contains(&t.value.as_str()),
                    "line {line}: unexpected group {}",
                    t.value
                ),
                "SYMLINK" => assert!(
                    t.value.starts_with("threadgauge/") && !t.value.contains(' '),
                    "line {line}: symlink {:?} outside /dev/threadgauge",
                    t.value
                ),
                "ATTRS" if matches!(t.attr.as_deref(), Some("idVendor" | "idProduct")) => {
                    assert!(
                        t.value.len() == 4 && t.value.chars().all(|c| c.is_ascii_hexdigit()),
                        "line {line}: USB id {:?} is not 4 hex digits",
                        t.value
                    )
                }
                _ => {}
            }
        }
        assert!(
            matches > 0,
            "line {line}: a rule without a match key applies to every device"
        );
        assert!(
            assigns > 0,
            "line {line}: a rule without an assignment does nothing"
        );
    }
}

fn rules_with(pred: impl Fn(&Token) -> bool) -> Vec<(usize, Vec<Token>)> {
    rules()
        .into_iter()
        .filter(|(_, toks)| toks.iter().any(&pred))
        .collect()
}

#[test]
fn laser_and_camera_get_stable_names_and_groups() {
    let laser = rules_with(|t| t.key == "SYMLINK" && t.value == "threadgauge/laser");
    assert!(!laser.is_empty(), "no /dev/threadgauge/laser rule");
    for (line, toks) in &laser {
        assert!(
            toks.iter()
                .any(|t| t.key == "SUBSYSTEM" && t.value == "tty"),
            "line {line}: laser rule must match SUBSYSTEM==\"tty\""
        );
        assert!(
            toks.iter()
                .any(|t| t.key == "GROUP" && t.value == "dialout"),
            "line {line}: laser rule must give group dialout"
        );
    }
    let camera = rules_with(|t| t.key == "SYMLINK" && t.value == "threadgauge/camera");
    assert!(
        camera.iter().any(|(_, t)| t
            .iter()
            .any(|t| t.key == "SUBSYSTEM" && t.value == "video4linux")),
        "no V4L2 camera rule"
    );
    // The USB3 Vision rule libaravis needs: interface class ef, subclass 05.
    let u3v = rules_with(|t| {
        t.key == "ENV"
            && t.attr.as_deref() == Some("ID_USB_INTERFACES")
            && t.value.contains("ef0500")
    });
    assert_eq!(u3v.len(), 1, "need exactly one USB3 Vision rule");
    let toks = &u3v[0].1;
    assert!(toks
        .iter()
        .any(|t| t.key == "SUBSYSTEM" && t.value == "usb"));
    assert!(toks
        .iter()
        .any(|t| t.key == "GROUP" && t.value == "plugdev"));
}

#[test]
fn udevadm_verify_when_available() {
    let help = Command::new("udevadm").args(["verify", "--help"]).output();
    match help {
        Ok(o) if o.status.success() => {
            let out = Command::new("udevadm")
                .args(["verify", RULES])
                .output()
                .expect("run udevadm verify");
            assert!(
                out.status.success(),
                "udevadm verify {RULES}: {}{}",
                String::from_utf8_lossy(&out.stdout),
                String::from_utf8_lossy(&out.stderr)
            );
        }
        _ => eprintln!("udevadm verify not available here; the syntax checks above stand alone"),
    }
}

#[test]
fn install_script_is_valid_bash_and_dry_runs() {
    let syntax = Command::new("bash")
        .args(["-n", INSTALL])
        .status()
        .expect("bash -n");
    assert!(syntax.success(), "{INSTALL} has a bash syntax error");
    let dir = tempfile::tempdir().unwrap();
    let out = Command::new("bash")
        .args([INSTALL, "--dry-run"])
        .env("UDEV_RULES_DIR", dir.path())
        .output()
        .expect("run install.sh --dry-run");
    let stdout = String::from_utf8_lossy(&out.stdout);
    assert!(
        out.status.success(),
        "{stdout}{}",
        String::from_utf8_lossy(&out.stderr)
    );
    assert!(stdout.contains("99-threadgauge.rules"), "{stdout}");
    assert!(
        std::fs::read_dir(dir.path()).unwrap().next().is_none(),
        "--dry-run must not install anything"
    );
}
