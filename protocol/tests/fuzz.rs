//! Fuzzing of what the protocol crate reads from outside: scenario TOML (both stages), the
//! `--fault` spec, and the scenario blob the world publishes to every role.
//!
//! Properties, for every input: no panic; memory bounded by the input's size (the counting
//! allocator of `tests/support/counting_alloc.rs` measures the largest request and the peak);
//! every error is one line and names where the problem is (a TOML path, the part of the spec,
//! the blob's field path); whatever is accepted is valid (stage 2 passes, the blob round-trips).
//! Case counts: `tests/support/fuzz.rs`; `docs/reliability.md`, "Fuzzing".

use proptest::prelude::*;
use standoff_protocol::scenario::{
    self, BlobError, EMBEDDED, FaultAction, NodeRef, Scenario, ScenarioError, embedded, load, parse_fault_spec,
};

#[path = "../../tests/support/counting_alloc.rs"]
mod counting_alloc;
#[path = "../../tests/support/fuzz.rs"]
mod fuzz;
use counting_alloc::{Memory, memory};
use fuzz::{config, wild_f64};

/// The tables and keys of the schema, for building values at real paths.
const KEYS: &[(&str, &[&str])] = &[
    ("", &["name", "seed", "duration", "ts", "substeps"]),
    ("target", &["position", "velocity", "q", "turn_rate_deg"]),
    ("wind", &["velocity"]),
    (
        "sensor",
        &["model", "sigma_range", "sigma_bearing_deg", "negative_range"],
    ),
    (
        "estimator",
        &[
            "q",
            "n_sigma",
            "fusion",
            "crlb_at",
            "init_sigma_v",
            "prior_sigma",
            "prior_position",
            "track_exchange",
        ],
    ),
    ("guidance", &["standoff", "lambda", "k", "feedforward", "pattern"]),
    ("comms", &["latency"]),
    ("timing", &["mode", "realtime_factor", "deadline_ms", "startup_ms"]),
    (
        "agents",
        &["position", "heading_deg", "v0", "v_min", "v_max", "omega_max"],
    ),
    ("faults", &["at", "action", "node", "share", "duration"]),
];

/// Parser memory per byte of text beyond which a parse counts as unbounded: the TOML parser
/// holds a document of many small values; the worst measured is 84 bytes per byte
/// (`x = [[],[],...]`, [`parse_memory_per_byte`]). Anything proportional passes, a claimed
/// length that is believed does not.
const PARSE_BYTES_PER_BYTE: usize = 400;
/// Allocation any parse may make whatever its size (buffers, the embedded defaults).
const PARSE_SLACK: usize = 1 << 20;

fn check_parse_memory(m: Memory, len: usize) {
    let bound = PARSE_SLACK + PARSE_BYTES_PER_BYTE * len;
    assert!(m.peak <= bound, "parsing {len} bytes peaked at {} bytes", m.peak);
    assert!(
        m.largest <= bound,
        "parsing {len} bytes asked for {} at once",
        m.largest
    );
}

/// Loads `text` under the meter and checks the properties every outcome must have.
fn check_load(text: &str) -> Result<Scenario, ScenarioError> {
    let (r, m) = memory(|| load(text));
    check_parse_memory(m, text.len());
    match &r {
        Ok(s) => {
            // Accepted means valid, and it travels to the roles unchanged.
            assert_eq!(s.validate(), Ok(()));
            assert_eq!(Scenario::from_blob(&s.to_blob()).as_ref().ok(), Some(s));
        }
        Err(e) => {
            assert!(!e.issues.is_empty(), "an error without an issue");
            for i in &e.issues {
                assert!(!i.path.is_empty() && !i.message.is_empty(), "{i:?}");
                let line = i.to_string();
                assert!(!line.contains(['\n', '\r']), "a multi-line issue: {line:?}");
            }
        }
    }
    r
}

/// A TOML value of any type, with the extremes of each.
fn toml_value() -> impl Strategy<Value = String> {
    let leaf = prop_oneof![
        any::<i64>().prop_map(|i| i.to_string()),
        Just("9223372036854775807".to_owned()),
        Just("-9223372036854775808".to_owned()),
        Just("99999999999999999999999".to_owned()),
        wild_f64().prop_map(toml_float),
        Just("1e309".to_owned()),
        Just("nan".to_owned()),
        Just("-inf".to_owned()),
        any::<bool>().prop_map(|b| b.to_string()),
        Just("1979-05-27T07:32:00Z".to_owned()),
        ".{0,40}".prop_map(|s| format!("{s:?}")),
        prop::sample::select(vec![
            "\"range_bearing\"",
            "\"bearing\"",
            "\"ekf\"",
            "\"kill\"",
            "\"drop\"",
            "\"agent:0\"",
            "\"agent:99\"",
            "\"agent:-1\"",
            "\"estimator\"",
            "\"realtime\"",
            "\"\"",
        ])
        .prop_map(str::to_owned),
    ];
    leaf.prop_recursive(3, 24, 4, |inner| {
        prop_oneof![
            prop::collection::vec(inner.clone(), 0..4).prop_map(|v| format!("[{}]", v.join(", "))),
            prop::collection::vec(("[a-z_]{1,8}", inner), 0..3).prop_map(|v| {
                let kv: Vec<String> = v.into_iter().map(|(k, v)| format!("{k} = {v}")).collect();
                format!("{{ {} }}", kv.join(", "))
            }),
        ]
    })
}

/// `v` as TOML writes a float.
fn toml_float(v: f64) -> String {
    if v.is_nan() {
        "nan".into()
    } else if v.is_infinite() {
        if v > 0.0 { "inf".into() } else { "-inf".into() }
    } else {
        format!("{v:?}")
    }
}

/// One edit of a scenario's text.
#[derive(Debug, Clone)]
enum Edit {
    /// Line `at` (modulo the count) gets `key = value` instead of its value.
    SetValue(usize, String),
    /// Line removed.
    Delete(usize),
    /// Line repeated.
    Duplicate(usize),
    /// A line inserted before line `at`.
    Insert(usize, String),
    /// Two lines swapped.
    Swap(usize, usize),
    /// The text cut at a byte (on a character boundary).
    Truncate(usize),
}

fn edit() -> impl Strategy<Value = Edit> {
    let line = prop_oneof![
        (prop::sample::select(KEYS.to_vec()), toml_value()).prop_flat_map(|((_, keys), v)| {
            prop::sample::select(keys.to_vec()).prop_map(move |k| format!("{k} = {v}"))
        }),
        prop::sample::select(KEYS.to_vec()).prop_map(|(t, _)| match t {
            "" => "".to_owned(),
            "agents" | "faults" => format!("[[{t}]]"),
            t => format!("[{t}]"),
        }),
        "[a-z_.\\[\\]\"= 0-9]{0,30}",
    ];
    prop_oneof![
        4 => (any::<usize>(), toml_value()).prop_map(|(a, v)| Edit::SetValue(a, v)),
        1 => any::<usize>().prop_map(Edit::Delete),
        1 => any::<usize>().prop_map(Edit::Duplicate),
        2 => (any::<usize>(), line).prop_map(|(a, l)| Edit::Insert(a, l)),
        1 => (any::<usize>(), any::<usize>()).prop_map(|(a, b)| Edit::Swap(a, b)),
        1 => any::<usize>().prop_map(Edit::Truncate),
    ]
}

fn apply(text: &str, edits: &[Edit]) -> String {
    let mut lines: Vec<String> = text.lines().map(str::to_owned).collect();
    for e in edits {
        let n = lines.len().max(1);
        match e {
            Edit::SetValue(a, v) => {
                if let Some(l) = lines.get_mut(a % n)
                    && let Some((k, _)) = l.split_once('=')
                {
                    *l = format!("{k}= {v}");
                }
            }
            Edit::Delete(a) if !lines.is_empty() => {
                lines.remove(a % n);
            }
            Edit::Duplicate(a) if !lines.is_empty() => {
                let l = lines[a % n].clone();
                lines.insert(a % n, l);
            }
            Edit::Insert(a, l) => lines.insert(a % (lines.len() + 1), l.clone()),
            Edit::Swap(a, b) if !lines.is_empty() => lines.swap(a % n, b % n),
            Edit::Truncate(a) => {
                let joined = lines.join("\n");
                let mut cut = a % (joined.len() + 1);
                while !joined.is_char_boundary(cut) {
                    cut -= 1;
                }
                lines = joined[..cut].lines().map(str::to_owned).collect();
            }
            _ => {}
        }
    }
    lines.join("\n")
}

/// Words that make the parser's paths interesting.
fn toml_soup() -> impl Strategy<Value = String> {
    let token = prop::sample::select(vec![
        "[", "]", "[[", "]]", "{", "}", "=", ",", ".", "\"", "'", "\n", " ", "#", "agents", "faults", "target", "name",
        "ts", "position", "1", "-1", "1.5e308", "nan", "inf", "true", "\"x\"", "\"\"\"", "\\u0000", "\u{feff}", "\r\n",
    ]);
    prop::collection::vec(token, 0..120).prop_map(|v| v.concat())
}

proptest! {
    #![proptest_config(config(4096))]

    /// Any text at all.
    #[test]
    fn scenario_any_text(text in any::<String>()) {
        let _ = check_load(&text);
    }

    /// TOML's own punctuation and the schema's words in any order.
    #[test]
    fn scenario_token_soup(text in toml_soup()) {
        let _ = check_load(&text);
    }
}

proptest! {
    #![proptest_config(config(2048))]

    /// An embedded scenario with a few edits: values of any type at real paths, lines deleted,
    /// repeated, inserted, swapped, the file cut short.
    #[test]
    fn scenario_mutated(which in 0..EMBEDDED.len(), edits in prop::collection::vec(edit(), 1..6)) {
        let text = apply(EMBEDDED[which].1, &edits);
        let _ = check_load(&text);
    }

    /// A value of any type at every key of the schema, one at a time: a stage-1 issue, if any,
    /// is at that key's path or its table's.
    #[test]
    fn scenario_value_at_every_key(table in 0..KEYS.len(), key in any::<prop::sample::Index>(), value in toml_value()) {
        let (t, keys) = KEYS[table];
        let k = keys[key.index(keys.len())];
        let text = match t {
            "" => format!("{k} = {value}\n{}", strip_key(embedded("paper").unwrap_or_default(), k)),
            "agents" | "faults" => format!(
                "{}\n[[{t}]]\n{k} = {value}\n",
                embedded("paper").unwrap_or_default()
            ),
            t => format!(
                "{}\n[{t}]\n{k} = {value}\n",
                strip_table(embedded("paper").unwrap_or_default(), t)
            ),
        };
        let _ = check_load(&text);
        // Stage 1 (types, enumerations, unknown keys) blames the key itself, or the table it
        // sits in when the value leaves the table's entry incomplete (a fault without a node).
        // Stage 2 may tie a well-typed value to other keys (a wind faster than the robots
        // blames each robot's v_min), so only stage 1 is held to the path.
        if let Err(e) = scenario::parse(&text) {
            let path = match t {
                "" => k.to_owned(),
                "agents" => format!("agents[2].{k}"),
                "faults" => format!("faults[0].{k}"),
                t => format!("{t}.{k}"),
            };
            let prefix = path.split('.').next().unwrap_or_default().to_owned();
            prop_assert!(
                e.issues.iter().any(|i| i.path.starts_with(&prefix) || i.path == "<file>"),
                "{path} = {value}: {:?}", e.issues
            );
        }
    }
}

proptest! {
    #![proptest_config(config(64))]

    /// Nesting as deep as the size limit allows, in arrays and inline tables, anywhere.
    #[test]
    fn scenario_deep_nesting(depth in 1usize..200_000, table in any::<bool>(), at_key in any::<bool>()) {
        let (open, close) = if table { ("{a=", "}") } else { ("[", "]") };
        let value = format!("{}1{}", open.repeat(depth), close.repeat(depth));
        let text = if at_key {
            format!("[target]\nposition = {value}\n")
        } else {
            format!("x = {value}\n")
        };
        let _ = check_load(&text);
    }

    /// Long strings and keys, up to the size limit, where a string goes and where it does not.
    #[test]
    fn scenario_long_strings(len in 0usize..(1 << 20), c in prop::char::any(), key in any::<bool>()) {
        let s: String = std::iter::repeat_n(c, len / c.len_utf8().max(1)).collect();
        let text = if key {
            format!("{:?} = 1\n", s)
        } else {
            format!("name = {:?}\n[[agents]]\n", s)
        };
        let _ = check_load(&text);
    }
}

/// `s` as a TOML basic string (every control character escaped).
fn toml_string(s: &str) -> String {
    let mut out = String::from("\"");
    for c in s.chars() {
        match c {
            '"' => out.push_str("\\\""),
            '\\' => out.push_str("\\\\"),
            c if c.is_control() => out.push_str(&format!("\\u{:04X}", c as u32)),
            c => out.push(c),
        }
    }
    out.push('"');
    out
}

proptest! {
    #![proptest_config(config(4096))]

    /// Keys and string values of any characters (newlines, controls, quotes), where the schema
    /// has a table, a choice or a node: every issue still prints as one line.
    #[test]
    fn scenario_any_key_or_string(key in any::<String>(), value in any::<String>(), table in any::<prop::sample::Index>()) {
        let tables = ["", "sensor", "estimator", "timing", "guidance"];
        let t = tables[table.index(tables.len())];
        let header = if t.is_empty() { String::new() } else { format!("[{t}]\n") };
        let chosen = match t {
            "sensor" => "model",
            "estimator" => "fusion",
            "timing" => "mode",
            "guidance" => "pattern",
            _ => "name",
        };
        let text = format!(
            "{header}{} = 1\n{chosen} = {}\n[[faults]]\nat = 1\nnode = {}\naction = {}\n",
            toml_string(&key),
            toml_string(&value),
            toml_string(&value),
            toml_string(&value),
        );
        let _ = check_load(&text);
    }
}

/// The paper scenario without its line `key = ...` at the top level.
fn strip_key(text: &str, key: &str) -> String {
    text.lines()
        .filter(|l| l.split('=').next().map(str::trim) != Some(key))
        .collect::<Vec<_>>()
        .join("\n")
}

/// The paper scenario without its table `[t]`.
fn strip_table(text: &str, t: &str) -> String {
    let mut out = Vec::new();
    let mut skipping = false;
    for l in text.lines() {
        if l.starts_with('[') {
            skipping = l.trim() == format!("[{t}]");
        }
        if !skipping {
            out.push(l);
        }
    }
    out.join("\n")
}

/// What every `--fault` outcome must satisfy: an error is one line that quotes the spec.
fn check_fault(spec: &str) -> Result<scenario::Fault, String> {
    let (r, m) = memory(|| parse_fault_spec(spec));
    check_parse_memory(m, spec.len());
    if let Err(e) = &r {
        assert!(e.starts_with("--fault "), "{e}");
        assert!(!e.contains(['\n', '\r']), "a multi-line error: {e:?}");
    }
    r
}

fn action_word() -> impl Strategy<Value = String> {
    prop_oneof![
        4 => prop::sample::select(vec!["kill", "restart", "stop", "continue", "drop"]).prop_map(str::to_owned),
        1 => "[a-zA-Z]{0,8}",
    ]
}

fn number_word() -> impl Strategy<Value = String> {
    prop_oneof![
        wild_f64().prop_map(|v| v.to_string()),
        any::<i64>().prop_map(|v| v.to_string()),
        prop::sample::select(vec!["", "x", "1e999", "-0", "NaN", "inf", "+5", "0x10", " 1"]).prop_map(str::to_owned),
    ]
}

proptest! {
    #![proptest_config(config(16384))]

    /// Any text as a spec.
    #[test]
    fn fault_spec_any_text(spec in any::<String>()) {
        let _ = check_fault(&spec);
    }

    /// `AT:ACTION:NODE[:SHARE:DURATION]` built from plausible and broken parts: an accepted spec
    /// says what it was given, a refused one names the broken part.
    #[test]
    fn fault_spec_parts(
        at in number_word(),
        action in action_word(),
        node in prop_oneof![
            Just("estimator".to_owned()),
            any::<u32>().prop_map(|i| format!("agent:{i}")),
            any::<i64>().prop_map(|i| format!("agent:{i}")),
            "[a-z:]{0,12}",
        ],
        extra in prop::collection::vec(number_word(), 0..4),
    ) {
        let mut spec = format!("{at}:{action}:{node}");
        for e in &extra {
            spec.push(':');
            spec.push_str(e);
        }
        match check_fault(&spec) {
            Ok(f) => {
                prop_assert_eq!(f.at.to_bits(), at.parse::<f64>().unwrap().to_bits());
                prop_assert_eq!(f.node.to_string(), node.clone());
                prop_assert_eq!(format!("{:?}", f.action).to_lowercase(), action.clone());
                prop_assert!(extra.len() <= 2 && (extra.is_empty() || f.action == FaultAction::Drop));
            }
            Err(e) => {
                let named = e.contains("AT") || e.contains("action") || e.contains("not a node")
                    || e.contains("SHARE:DURATION") || e.contains("is not a number")
                    || e.contains("expected AT:ACTION:NODE");
                prop_assert!(named, "{}", e);
            }
        }
    }

    /// Every fault the parser can give back round-trips through its spec.
    #[test]
    fn fault_spec_round_trips(
        at in 0.0..1e9f64,
        action in 0..5usize,
        node in prop_oneof![Just(NodeRef::Estimator), any::<u32>().prop_map(NodeRef::Agent)],
        share in 0.0..=1.0f64,
        duration in 0.0..1e6f64,
    ) {
        let actions = [FaultAction::Kill, FaultAction::Restart, FaultAction::Stop, FaultAction::Continue, FaultAction::Drop];
        let a = actions[action];
        let word = format!("{a:?}").to_lowercase();
        let spec = if a == FaultAction::Drop {
            format!("{at}:{word}:{node}:{share}:{duration}")
        } else {
            format!("{at}:{word}:{node}")
        };
        let f = check_fault(&spec).unwrap();
        prop_assert_eq!((f.at, f.action, f.node), (at, a, node));
        if a == FaultAction::Drop {
            prop_assert_eq!((f.share, f.duration), (share, duration));
        }
    }
}

/// The largest single allocation and the peak a blob of `len` bytes may cause: a blob is
/// decoded within [`scenario::MAX_BLOB_BYTES`] whatever it claims, and holds no more than its
/// own size in strings and lists (plus the decoder's small preallocations).
fn check_blob_memory(m: Memory, len: usize) {
    let bound = 2 * scenario::MAX_BLOB_BYTES + 64 * len;
    assert!(
        m.largest <= bound,
        "a {len}-byte blob asked for {} bytes at once",
        m.largest
    );
    assert!(m.peak <= bound, "a {len}-byte blob peaked at {} bytes", m.peak);
}

fn check_blob(bytes: &[u8]) -> Result<Scenario, BlobError> {
    let (r, m) = memory(|| Scenario::from_blob(bytes));
    check_blob_memory(m, bytes.len());
    match &r {
        Ok(s) => assert_eq!(s.validate(), Ok(()), "an invalid scenario out of a blob"),
        Err(e) => assert!(!e.to_string().contains('\n'), "{e}"),
    }
    r
}

/// The blobs of the embedded scenarios.
fn valid_blobs() -> Vec<Vec<u8>> {
    EMBEDDED
        .iter()
        .map(|(_, t)| load(t).expect("an embedded scenario loads").to_blob())
        .collect()
}

/// One edit of a blob's bytes.
#[derive(Debug, Clone)]
enum ByteEdit {
    Set(usize, u8),
    Delete(usize),
    Insert(usize, u8),
    Truncate(usize),
    /// A varint length claim (bincode's 0xFD prefix + 8 bytes) written over the bytes at `at`.
    Claim(usize, u64),
    /// A float's 8 bytes overwritten with NaN, infinity or an extreme.
    Float(usize, f64),
}

fn byte_edit() -> impl Strategy<Value = ByteEdit> {
    prop_oneof![
        3 => (any::<usize>(), any::<u8>()).prop_map(|(a, b)| ByteEdit::Set(a, b)),
        1 => any::<usize>().prop_map(ByteEdit::Delete),
        1 => (any::<usize>(), any::<u8>()).prop_map(|(a, b)| ByteEdit::Insert(a, b)),
        1 => any::<usize>().prop_map(ByteEdit::Truncate),
        2 => (any::<usize>(), prop_oneof![any::<u64>(), Just(u64::MAX), 1u64 << 20..1u64 << 40]).prop_map(|(a, n)| ByteEdit::Claim(a, n)),
        2 => (any::<usize>(), wild_f64()).prop_map(|(a, v)| ByteEdit::Float(a, v)),
    ]
}

fn apply_bytes(mut b: Vec<u8>, edits: &[ByteEdit]) -> Vec<u8> {
    for e in edits {
        let n = b.len().max(1);
        match *e {
            ByteEdit::Set(a, v) if !b.is_empty() => b[a % n] = v,
            ByteEdit::Delete(a) if !b.is_empty() => {
                b.remove(a % n);
            }
            ByteEdit::Insert(a, v) => b.insert(a % (b.len() + 1), v),
            ByteEdit::Truncate(a) => b.truncate(a % (b.len() + 1)),
            ByteEdit::Claim(a, len) => {
                let mut claim = vec![0xFD];
                claim.extend_from_slice(&len.to_le_bytes());
                let at = (a % n).min(b.len());
                let end = (at + claim.len()).min(b.len());
                b.splice(at..end, claim);
            }
            ByteEdit::Float(a, v) if b.len() >= 8 => {
                let at = a % (b.len() - 7);
                b[at..at + 8].copy_from_slice(&v.to_le_bytes());
            }
            _ => {}
        }
    }
    b
}

proptest! {
    #![proptest_config(config(8192))]

    /// Any bytes at all, and any bytes after the right version header.
    #[test]
    fn blob_any_bytes(mut bytes in prop::collection::vec(any::<u8>(), 0..2048), versioned in any::<bool>()) {
        if versioned {
            bytes.splice(0..bytes.len().min(4), scenario::BLOB_VERSION.to_le_bytes());
        }
        let _ = check_blob(&bytes);
    }

    /// The embedded scenarios' blobs with a few bytes changed, removed, inserted, cut off,
    /// a length claimed or a float made NaN, infinite or extreme.
    #[test]
    fn blob_mutated(which in 0..EMBEDDED.len(), edits in prop::collection::vec(byte_edit(), 1..5)) {
        let b = apply_bytes(valid_blobs().swap_remove(which), &edits);
        let _ = check_blob(&b);
    }
}

/// Regression: a blob whose name claims a gigabyte had the decoder allocate the gigabyte (and
/// a claim of a terabyte aborted the process) before it noticed the blob ends: bincode 2 sizes
/// a byte string by its claimed length unless the decoder is given a limit. Without the limit
/// this fails on `largest` (1 GiB asked at once).
#[test]
fn a_blob_claiming_a_huge_string_allocates_nothing_of_that_size() {
    for claim in [1u64 << 30, 1 << 40, u64::MAX] {
        let mut b = scenario::BLOB_VERSION.to_le_bytes().to_vec();
        b.push(0xFD);
        b.extend_from_slice(&claim.to_le_bytes());
        b.extend_from_slice(b"paper");
        let (r, m) = memory(|| Scenario::from_blob(&b));
        assert!(matches!(r, Err(BlobError::Malformed(_))), "{claim}: {r:?}");
        check_blob_memory(m, b.len());
    }
}

/// Regression: a blob is the scenario a role will run, from a process that may not be the
/// world; one that decodes but breaks stage 2 (65 agents, a zero period) was handed to the
/// role as it was. Now it is refused with the TOML path of what is wrong.
#[test]
fn a_blob_of_an_invalid_scenario_is_refused_with_its_paths() {
    let mut s = load(embedded("paper").unwrap()).unwrap().with_agent_count(65);
    s.ts = 0.0;
    match Scenario::from_blob(&s.to_blob()) {
        Err(BlobError::Invalid(e)) => {
            let paths: Vec<&str> = e.issues.iter().map(|i| i.path.as_str()).collect();
            assert!(paths.contains(&"agents") && paths.contains(&"ts"), "{paths:?}");
        }
        other => panic!("an invalid scenario out of a blob: {other:?}"),
    }
    let ok = load(embedded("paper").unwrap()).unwrap();
    assert_eq!(Scenario::from_blob(&ok.to_blob()).unwrap(), ok);
}

/// A blob over the size limit is refused before it is decoded.
#[test]
fn a_blob_over_the_limit_is_refused_unread() {
    let mut b = load(embedded("paper").unwrap()).unwrap().to_blob();
    b.resize(scenario::MAX_BLOB_BYTES + 1, 0);
    let (r, m) = memory(|| Scenario::from_blob(&b));
    assert!(matches!(r, Err(BlobError::TooLarge { .. })), "{r:?}");
    assert!(m.peak < 4096, "{m:?}");
}

/// The deepest nesting a scenario within the size limit can hold, at once.
#[test]
fn the_deepest_nesting_within_the_size_limit_is_an_error_not_a_crash() {
    for (open, close) in [("[", "]"), ("{a=", "}")] {
        let depth = (1 << 20) / (open.len() + close.len()) - 4;
        let text = format!("x = {}{}", open.repeat(depth), close.repeat(depth));
        assert!(check_load(&text).is_err());
    }
}

/// The parser's peak memory per byte of text for the worst shapes found, printed:
/// `cargo test --release -p standoff-protocol --test fuzz -- --ignored --nocapture parse_memory`.
#[test]
#[ignore]
fn parse_memory_per_byte() {
    let inputs: Vec<(&str, String)> = vec![
        (
            "deep arrays",
            format!("x = {}{}", "[".repeat(400_000), "]".repeat(400_000)),
        ),
        (
            "deep tables",
            format!("x = {}1{}", "{a=".repeat(200_000), "}".repeat(200_000)),
        ),
        ("agents", "[[agents]]\n".repeat(90_000)),
        ("faults", "[[faults]]\nat=1\nnode=\"agent:0\"\n".repeat(30_000)),
        ("arrays", format!("x = [{}]", "[],".repeat(300_000))),
        ("long name", format!("name = \"{}\"", "a".repeat(1 << 20))),
        ("paper", embedded("paper").unwrap().to_owned()),
    ];
    for (what, t) in inputs {
        let (_, m) = memory(|| load(&t));
        println!(
            "{what}: {} bytes, peak {} ({:.1}/byte), largest {}",
            t.len(),
            m.peak,
            m.peak as f64 / t.len() as f64,
            m.largest
        );
    }
}
