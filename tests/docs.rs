//! The manual's examples, checked against the code: every TOML scene or settings snippet in
//! README.md and docs/ loads, every message example in the docs round-trips through the
//! daemon's codec, and every `particled ...` command line names real verbs and flags.
//!
//! Code blocks say what they are in their info string: ```` ```toml scene ````,
//! ```` ```toml settings ````, ```` ```json State ```` (any message name). A TOML or JSON block
//! that says nothing is an error here, so that no example escapes the check.

use std::collections::{BTreeMap, HashMap};
use std::path::{Path, PathBuf};
use std::process::Command;

use particled::daemon::config::Settings;
use particled::protocol::{
    self, ControlCmd, Error, Event, ForceCmd, Info, Message, ParamCmd, Snapshot, State, Stats,
};
use particled::sim::scene::Scene;
use serde_json::Value;

mod common;

/// One fenced code block of a markdown file.
struct Block {
    file: String,
    line: usize,
    info: String,
    text: String,
}

fn root() -> PathBuf {
    PathBuf::from(env!("CARGO_MANIFEST_DIR"))
}

/// README.md and every page of docs/.
fn pages() -> Vec<PathBuf> {
    let mut pages = vec![root().join("README.md")];
    let mut docs: Vec<PathBuf> = std::fs::read_dir(root().join("docs"))
        .expect("docs/ exists")
        .map(|e| e.expect("a readable docs/ entry").path())
        .filter(|p| p.extension().is_some_and(|e| e == "md"))
        .collect();
    docs.sort();
    assert!(
        docs.len() >= 8,
        "docs/ has one page per topic, found {docs:?}"
    );
    pages.extend(docs);
    pages
}

fn name(path: &Path) -> String {
    path.strip_prefix(root())
        .unwrap_or(path)
        .display()
        .to_string()
}

fn blocks(path: &Path) -> Vec<Block> {
    let text = std::fs::read_to_string(path).expect("a readable page");
    let mut blocks = Vec::new();
    let mut open: Option<Block> = None;
    for (i, line) in text.lines().enumerate() {
        if let Some(fence) = line.trim_start().strip_prefix("```") {
            match open.take() {
                Some(block) => blocks.push(block),
                None => {
                    open = Some(Block {
                        file: name(path),
                        line: i + 1,
                        info: fence.trim().to_string(),
                        text: String::new(),
                    })
                }
            }
        } else if let Some(block) = open.as_mut() {
            block.text.push_str(line);
            block.text.push('\n');
        }
    }
    assert!(
        open.is_none(),
        "{}: a code block is never closed",
        name(path)
    );
    blocks
}

fn all_blocks() -> Vec<Block> {
    pages().iter().flat_map(|p| blocks(p)).collect()
}

#[test]
fn every_toml_snippet_loads() {
    let mut scenes = 0;
    let mut failures = Vec::new();
    for block in all_blocks() {
        let mut words = block.info.split_whitespace();
        if words.next() != Some("toml") {
            continue;
        }
        let origin = format!("{}:{}", block.file, block.line);
        match words.next() {
            Some("scene") => {
                scenes += 1;
                if let Err(e) = Scene::parse(&block.text, &origin) {
                    failures.push(format!("{origin}: the scene does not load: {e}"));
                }
            }
            Some("settings") => {
                if let Err(e) = Settings::from_toml(&block.text, Path::new(&origin)) {
                    failures.push(format!("{origin}: the settings do not load: {e}"));
                }
            }
            other => failures.push(format!(
                "{origin}: a toml block must say `toml scene` or `toml settings`, not {other:?}"
            )),
        }
    }
    assert!(failures.is_empty(), "{}", failures.join("\n"));
    assert!(
        scenes >= 2,
        "the docs show scenes: found {scenes} scene snippets"
    );
}

/// Encodes `example` as a client would, decodes it as `T` with the daemon's codec, encodes
/// that again and returns it as JSON.
fn round_trip<T: Message>(example: &Value) -> Result<Value, String> {
    let payload = rmp_serde::to_vec_named(example).map_err(|e| e.to_string())?;
    let message: T = protocol::decode(&payload).map_err(|e| e.to_string())?;
    rmp_serde::from_slice(&protocol::encode(&message)).map_err(|e| e.to_string())
}

/// JSON values equal as messages: numbers by value (an integer in a float field comes back
/// as a float), maps regardless of order.
fn same(a: &Value, b: &Value) -> bool {
    match (a, b) {
        (Value::Number(x), Value::Number(y)) => x.as_f64() == y.as_f64(),
        (Value::Array(x), Value::Array(y)) => {
            x.len() == y.len() && x.iter().zip(y).all(|(x, y)| same(x, y))
        }
        (Value::Object(x), Value::Object(y)) => {
            x.len() == y.len() && x.iter().all(|(k, v)| y.get(k).is_some_and(|w| same(v, w)))
        }
        _ => a == b,
    }
}

#[test]
fn every_message_example_round_trips_through_the_codec() {
    type Check = fn(&Value) -> Result<Value, String>;
    let codecs: HashMap<&str, Check> = HashMap::from([
        ("State", round_trip::<State> as Check),
        ("Stats", round_trip::<Stats>),
        ("Event", round_trip::<Event>),
        ("Error", round_trip::<Error>),
        ("Info", round_trip::<Info>),
        ("Snapshot", round_trip::<Snapshot>),
        ("ForceCmd", round_trip::<ForceCmd>),
        ("ParamCmd", round_trip::<ParamCmd>),
        ("ControlCmd", round_trip::<ControlCmd>),
    ]);
    let mut seen: BTreeMap<String, usize> = BTreeMap::new();
    let mut failures = Vec::new();
    for block in all_blocks() {
        let mut words = block.info.split_whitespace();
        if words.next() != Some("json") {
            continue;
        }
        let origin = format!("{}:{}", block.file, block.line);
        let Some(kind) = words.next() else {
            failures.push(format!("{origin}: a json block must name its message"));
            continue;
        };
        let Some(check) = codecs.get(kind) else {
            failures.push(format!("{origin}: no message is called {kind}"));
            continue;
        };
        *seen.entry(kind.to_string()).or_default() += 1;
        let example: Value = match serde_json::from_str(&block.text) {
            Ok(v) => v,
            Err(e) => {
                failures.push(format!("{origin}: not JSON: {e}"));
                continue;
            }
        };
        match check(&example) {
            Ok(back) if same(&example, &back) => {}
            Ok(back) => failures.push(format!("{origin}: {kind} came back as {back}")),
            Err(e) => failures.push(format!("{origin}: not a {kind}: {e}")),
        }
    }
    assert!(failures.is_empty(), "{}", failures.join("\n"));
    for kind in codecs.keys() {
        assert!(
            seen.contains_key(*kind),
            "the message reference has no example of {kind}"
        );
    }
}

/// What `particled <path> --help` offers: its flags and its sub-verbs.
#[derive(Default)]
struct Verb {
    flags: Vec<String>,
    verbs: Vec<String>,
}

fn help(path: &[String]) -> Verb {
    let output = Command::new(env!("CARGO_BIN_EXE_particled"))
        .args(path)
        .arg("--help")
        .output()
        .expect("the particled binary runs");
    assert!(
        output.status.success(),
        "particled {} --help fails",
        path.join(" ")
    );
    let text = String::from_utf8_lossy(&output.stdout);
    let mut verb = Verb::default();
    let mut in_commands = false;
    for line in text.lines() {
        if line.starts_with("Commands:") {
            in_commands = true;
            continue;
        }
        if !line.starts_with(' ') {
            in_commands = false;
        }
        let words: Vec<&str> = line.split_whitespace().collect();
        if in_commands {
            if let Some(first) = words.first() {
                verb.verbs.push(first.to_string());
            }
        }
        for word in words.iter().take(2) {
            let word = word.trim_end_matches(',');
            if let Some(flag) = word.strip_prefix("--") {
                let flag = flag.split(['=', '<', ' ']).next().unwrap_or(flag);
                verb.flags.push(format!("--{flag}"));
            }
        }
    }
    verb
}

/// The command lines in the docs: lines of code blocks and inline code spans that start with
/// `particled ` (also after a `$ ` prompt, `cargo run --release -- ` or `target/release/`),
/// with indented continuation lines (`[--flag ...]`) joined to them.
fn command_lines() -> Vec<(String, String)> {
    let starts = [
        "particled ",
        "target/release/particled ",
        "cargo run --release -- ",
    ];
    let command = |line: &str| -> Option<String> {
        let line = line.trim().trim_start_matches("$ ");
        starts.iter().find_map(|s| {
            line.strip_prefix(s)
                .map(|rest| format!("particled {}", rest.trim()))
        })
    };
    let mut lines = Vec::new();
    for page in pages() {
        for block in blocks(&page) {
            if block.info.starts_with("toml") || block.info.starts_with("json") {
                continue;
            }
            let origin = format!("{}:{}", block.file, block.line);
            let mut last: Option<String> = None;
            for line in block.text.lines() {
                let trimmed = line.trim_start();
                let continues = line.starts_with(' ')
                    && (trimmed.starts_with('[') || trimmed.starts_with("--"));
                match (continues, last.as_mut()) {
                    (true, Some(open)) => {
                        open.push(' ');
                        open.push_str(trimmed);
                    }
                    _ => {
                        if let Some(done) = last.take() {
                            lines.push((origin.clone(), done));
                        }
                        last = command(line);
                    }
                }
            }
            if let Some(done) = last {
                lines.push((origin.clone(), done));
            }
        }
        let text = std::fs::read_to_string(&page).expect("a readable page");
        for (i, line) in text.lines().enumerate() {
            for (j, span) in line.split('`').enumerate() {
                if j % 2 == 1 {
                    if let Some(c) = command(span) {
                        lines.push((format!("{}:{}", name(&page), i + 1), c));
                    }
                }
            }
        }
    }
    lines
}

#[test]
fn every_command_line_names_real_verbs_and_flags() {
    let mut helps: HashMap<Vec<String>, Verb> = HashMap::new();
    let mut failures = Vec::new();
    let lines = command_lines();
    assert!(
        lines.len() >= 30,
        "the docs show command lines: found {}",
        lines.len()
    );
    for (origin, line) in &lines {
        // Drop a trailing comment and the shell's pipes and redirections.
        let line = line.split(" #").next().unwrap_or(line);
        let line = line.split(['|', '>']).next().unwrap_or(line);
        let words: Vec<&str> = line.split_whitespace().skip(1).collect();
        let mut path: Vec<String> = Vec::new();
        let mut rest = &words[..];
        loop {
            let verb = helps.entry(path.clone()).or_insert_with(|| help(&path));
            match rest.first() {
                // `particled help VERB` takes verb names, not flags.
                Some(&"help") => {
                    rest = &[];
                    break;
                }
                Some(word) if verb.verbs.iter().any(|v| v == word) => {
                    path.push(word.to_string());
                    rest = &rest[1..];
                }
                Some(word) if !verb.verbs.is_empty() && !word.starts_with('-') => {
                    failures.push(format!(
                        "{origin}: `{line}`: particled {} has no verb {word}",
                        path.join(" ")
                    ));
                    break;
                }
                _ => break,
            }
        }
        let verb = helps.entry(path.clone()).or_insert_with(|| help(&path));
        for word in rest {
            for piece in word.split(['[', ']', '(', ')', '\\']) {
                let Some(flag) = piece.strip_prefix("--") else {
                    continue;
                };
                let flag = format!("--{}", flag.split(['=', '.']).next().unwrap_or(flag));
                if flag.len() > 2 && !verb.flags.contains(&flag) {
                    failures.push(format!(
                        "{origin}: `{line}`: particled {} has no flag {flag}",
                        path.join(" ")
                    ));
                }
            }
        }
    }
    assert!(failures.is_empty(), "{}", failures.join("\n"));
}

#[test]
fn the_checks_catch_what_they_are_for() {
    // A scene with a field the format does not have, a message with a wrong field, and a
    // flag the binary lacks are each caught.
    assert!(Scene::parse("name = \"x\"\nbogus = 1\n", "snippet").is_err());
    let bad: Value =
        serde_json::json!({"op": "set", "id": "p", "particles": [0], "forse": [0, 1, 0]});
    assert!(round_trip::<ForceCmd>(&bad).is_err());
    let ctl = help(&["ctl".to_string()]);
    assert!(ctl.verbs.iter().any(|v| v == "pause"));
    let set = help(&["force".to_string(), "set".to_string()]);
    assert!(set.flags.iter().any(|f| f == "--particles"));
    assert!(!set.flags.iter().any(|f| f == "--stiffness"));
}

/// GitHub's anchor for a heading: lower case, punctuation dropped, spaces as dashes.
fn anchor(heading: &str) -> String {
    heading
        .trim()
        .to_lowercase()
        .chars()
        .filter(|c| c.is_alphanumeric() || *c == ' ' || *c == '-' || *c == '_')
        .map(|c| if c == ' ' { '-' } else { c })
        .collect()
}

fn anchors(path: &Path) -> Vec<String> {
    let text = std::fs::read_to_string(path).unwrap_or_default();
    let mut in_code = false;
    let mut found = Vec::new();
    for line in text.lines() {
        if line.trim_start().starts_with("```") {
            in_code = !in_code;
        } else if !in_code && line.starts_with('#') {
            found.push(anchor(line.trim_start_matches('#')));
        }
    }
    found
}

#[test]
fn every_relative_link_points_at_a_file_and_heading() {
    let mut failures = Vec::new();
    let mut links = 0;
    for page in pages() {
        let text = std::fs::read_to_string(&page).expect("a readable page");
        let dir = page.parent().expect("a page is in a directory");
        for (i, line) in text.lines().enumerate() {
            for piece in line.split("](").skip(1) {
                let Some(target) = piece.split(')').next() else {
                    continue;
                };
                if target.contains("://") || target.starts_with("mailto:") {
                    continue;
                }
                links += 1;
                let (file, heading) = target.split_once('#').unwrap_or((target, ""));
                let file = if file.is_empty() {
                    page.clone()
                } else {
                    dir.join(file)
                };
                let origin = format!("{}:{}", name(&page), i + 1);
                if !file.exists() {
                    failures.push(format!("{origin}: {target}: no such file"));
                } else if !heading.is_empty() && !anchors(&file).iter().any(|a| a == heading) {
                    failures.push(format!("{origin}: {target}: no such heading"));
                }
            }
        }
    }
    assert!(
        links >= 20,
        "the pages link to each other: found {links} links"
    );
    assert!(failures.is_empty(), "{}", failures.join("\n"));
}

/// Paths the pages tell a user to make (kept out of git), so not in a clone, and what is under
/// them.
const MADE_BY_THE_USER: [&str; 3] = [
    "config/zenoh/credentials.txt",
    "config/zenoh/secure-client.local.json5",
    "config/zenoh/certs",
];

#[test]
fn every_project_path_named_exists() {
    // Paths the pages name, like `tests/daemon/` or config/scenes/chain.toml: a file that moved
    // or went leaves the page pointing at nothing.
    let roots = [
        "src/", "tests/", "config/", "benches/", "scripts/", "clients/", "report/", "docs/",
    ];
    let mut failures = Vec::new();
    let mut named = 0;
    for page in pages() {
        let text = std::fs::read_to_string(&page).expect("a readable page");
        for (i, line) in text.lines().enumerate() {
            for word in line.split(|c: char| {
                c.is_whitespace()
                    || matches!(c, '`' | '(' | ')' | '[' | ']' | ',' | ';' | '"' | '\'')
            }) {
                let Some(start) = roots.iter().find_map(|r| word.find(r)) else {
                    continue;
                };
                // Only a path of this project: preceded by nothing, `./` or `../`.
                let before = &word[..start];
                if !(before.is_empty() || before == "../" || before == "./") {
                    continue;
                }
                let path = word[start..].trim_end_matches(['.', ':', '*']);
                if path.contains(['<', '>', '{', '$', '*'])
                    || MADE_BY_THE_USER.iter().any(|m| path.starts_with(m))
                {
                    continue;
                }
                named += 1;
                if !root().join(path).exists() {
                    failures.push(format!("{}:{}: {path}: no such path", name(&page), i + 1));
                }
            }
        }
    }
    assert!(
        named >= 30,
        "the pages name the project's files: found {named}"
    );
    assert!(failures.is_empty(), "{}", failures.join("\n"));
}

/// The Python command lines in the docs: `python3 scripts/X.py ...`, `.venv/bin/python
/// scripts/X.py ...`, `python -m particled_client ...`, in code blocks or inline code: the
/// program (a script path or `-m particled_client`) and its words.
fn python_lines() -> Vec<(String, Vec<String>, String)> {
    let mut found = Vec::new();
    for page in pages() {
        let text = std::fs::read_to_string(&page).expect("a readable page");
        for (i, line) in text.lines().enumerate() {
            for span in line.split('`') {
                let span = span.split(" #").next().unwrap_or(span);
                let words: Vec<&str> = span.split_whitespace().collect();
                let Some(at) = words
                    .iter()
                    .position(|w| matches!(*w, "python" | "python3" | ".venv/bin/python"))
                else {
                    continue;
                };
                let program: Vec<String> = match words.get(at + 1..at + 3) {
                    Some(["-m", "particled_client"]) => {
                        vec!["-m".into(), "particled_client".into()]
                    }
                    _ => match words.get(at + 1) {
                        Some(s) if s.starts_with("scripts/") && s.ends_with(".py") => {
                            vec![s.to_string()]
                        }
                        _ => continue,
                    },
                };
                let rest = words[at + 1 + program.len()..].join(" ");
                found.push((format!("{}:{}", name(&page), i + 1), program, rest));
            }
        }
    }
    found
}

#[test]
fn every_python_command_line_names_real_options() {
    let lines = python_lines();
    assert!(
        lines.len() >= 5,
        "the docs run the Python clients: found {}",
        lines.len()
    );
    let python = common::python();
    let mut helps: HashMap<Vec<String>, String> = HashMap::new();
    let mut failures = Vec::new();
    for (origin, program, rest) in &lines {
        let help = helps.entry(program.clone()).or_insert_with(|| {
            let output = Command::new(&python)
                .args(program)
                .arg("--help")
                .current_dir(root())
                .output()
                .expect("the project's Python runs");
            assert!(
                output.status.success(),
                "{} --help fails: {}",
                program.join(" "),
                String::from_utf8_lossy(&output.stderr)
            );
            String::from_utf8_lossy(&output.stdout).into_owned()
        });
        for word in rest.split_whitespace() {
            for piece in word.split(['[', ']', '(', ')', '|']) {
                let Some(flag) = piece.strip_prefix("--") else {
                    continue;
                };
                let flag = format!("--{}", flag.split('=').next().unwrap_or(flag));
                let offered = help
                    .split(|c: char| c.is_whitespace() || c == ',' || c == '[')
                    .any(|w| w == flag);
                if flag.len() > 2 && !offered {
                    failures.push(format!(
                        "{origin}: `{} {rest}` has no option {flag}",
                        program.join(" ")
                    ));
                }
            }
        }
    }
    assert!(failures.is_empty(), "{}", failures.join("\n"));
}
