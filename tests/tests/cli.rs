//! The command line without a swarm: scenarios print and check, bad input gets one clear line
//! per problem naming the TOML key, and the documented exit code; nothing is spawned.

mod common;

use std::io::Write;
use std::process::{Command, Output, Stdio};

fn standoff(args: &[&str], stdin: Option<&str>) -> Output {
    let mut child = Command::new(common::standoff_bin())
        .args(args)
        .stdin(Stdio::piped())
        .stdout(Stdio::piped())
        .stderr(Stdio::piped())
        .spawn()
        .expect("spawn standoff");
    if let Some(text) = stdin {
        child
            .stdin
            .take()
            .expect("stdin")
            .write_all(text.as_bytes())
            .expect("write stdin");
    }
    drop(child.stdin.take());
    child.wait_with_output().expect("wait")
}

const INVALID: i32 = 2;

#[test]
fn every_embedded_scenario_prints_and_checks() {
    for name in [
        "paper",
        "paper-original",
        "single-robot",
        "four-robots-wind",
        "turning-target",
    ] {
        let out = standoff(&["scenario", name], None);
        assert!(out.status.success(), "scenario {name}");
        let text = String::from_utf8(out.stdout).unwrap();
        assert!(text.contains('#'), "{name} is commented");
        let check = standoff(&["check", "-"], Some(&text));
        assert!(
            check.status.success(),
            "check {name}: {}",
            String::from_utf8_lossy(&check.stderr)
        );
    }
    let out = standoff(&["scenario", "nope"], None);
    assert_eq!(out.status.code(), Some(INVALID));
}

/// `check` reports both stages in one go (a typo does not hide a bad value), and refuses a
/// scenario larger than a parser should hold before parsing it.
#[test]
fn check_reports_everything_and_refuses_a_huge_file() {
    let paper = String::from_utf8(standoff(&["scenario", "paper"], None).stdout).unwrap();
    let text = format!(
        "tyop = 1\n{}",
        paper.replace("sigma_range = 200.0", "sigma_range = -5.0")
    );
    let out = standoff(&["check", "-"], Some(&text));
    let err = String::from_utf8_lossy(&out.stderr);
    assert_eq!(out.status.code(), Some(INVALID), "{err}");
    assert!(
        err.contains("tyop: unknown key") && err.contains("sensor.sigma_range: must be > 0"),
        "{err}"
    );
    let mut huge = paper.clone();
    while huge.len() <= 1 << 20 {
        huge.push_str("# padding padding padding padding padding padding padding padding\n");
    }
    let out = standoff(&["check", "-"], Some(&huge));
    let err = String::from_utf8_lossy(&out.stderr);
    assert_eq!(out.status.code(), Some(INVALID), "{err}");
    assert!(err.contains("larger than 1024 KiB"), "{err}");
}

/// Each case: a modification of the paper scenario, and the TOML key the error must name.
#[test]
fn bad_scenarios_name_the_key_and_exit_2() {
    let paper = String::from_utf8(standoff(&["scenario", "paper"], None).stdout).unwrap();
    let cases: Vec<(&str, String, &str)> = vec![
        (
            "unknown key",
            paper.replace("[wind]", "[wind]\ngust = 3.0"),
            "wind.gust",
        ),
        (
            "wrong type",
            paper.replace("duration = 300.0", "duration = \"long\""),
            "duration",
        ),
        (
            "negative sigma",
            paper.replace("sigma_range = 200.0", "sigma_range = -200.0"),
            "sensor.sigma_range",
        ),
        (
            "v_min > v_max",
            paper.replacen("v_min = 15.0", "v_min = 30.0", 1),
            "agents[0].v_max",
        ),
        (
            "too slow",
            paper.replace("velocity = [10.0, 0.0]", "velocity = [16.0, 0.0]"),
            "agents[0].v_min",
        ),
        (
            "zero agents",
            paper.split("[[agents]]").next().unwrap().to_owned(),
            "agents",
        ),
        (
            "fault on a missing node",
            format!("{paper}\n[[faults]]\nat = 10.0\naction = \"kill\"\nnode = \"agent:9\"\n"),
            "faults[0].node",
        ),
        (
            "bad enum",
            paper.replace("model = \"range_bearing\"", "model = \"sonar\""),
            "sensor.model",
        ),
    ];
    let dir = tempfile::tempdir().unwrap();
    for (what, text, key) in &cases {
        let path = dir.path().join("bad.toml");
        std::fs::write(&path, text).unwrap();
        let p = path.display().to_string();
        for cmd in [
            vec!["check", p.as_str()],
            vec!["run", p.as_str(), "--out", dir.path().to_str().unwrap()],
        ] {
            let out = standoff(&cmd, None);
            let err = String::from_utf8_lossy(&out.stderr);
            assert_eq!(out.status.code(), Some(INVALID), "{what} ({cmd:?}): {err}");
            let line = err
                .lines()
                .find(|l| l.contains(&format!(": {key}: ")))
                .unwrap_or_else(|| panic!("{what}: no line naming {key} in:\n{err}"));
            assert!(line.starts_with("standoff: "), "{line}");
            assert!(!err.contains("panicked"), "{what}: {err}");
        }
        // `run` refused before spawning anything: no run directory appeared.
        assert!(!dir.path().join("telemetry.csv").exists());
    }
}

#[test]
fn all_errors_of_a_file_come_at_once() {
    let text = "bogus = 1\nduration = \"x\"\n[sensor]\ncolour = 1\n";
    let out = standoff(&["check", "-"], Some(text));
    let err = String::from_utf8_lossy(&out.stderr);
    assert_eq!(out.status.code(), Some(INVALID));
    for key in ["bogus", "duration", "sensor.colour"] {
        assert!(err.contains(&format!(": {key}: ")), "{key} missing in:\n{err}");
    }
}

#[test]
fn bad_command_lines_are_refused() {
    let out = standoff(&["run", "--agents", "0"], None);
    assert_eq!(out.status.code(), Some(INVALID));
    let out = standoff(&["run", "--fault", "soon:kill:agent:1"], None);
    assert_eq!(out.status.code(), Some(INVALID));
    assert!(String::from_utf8_lossy(&out.stderr).contains("--fault"));
    let out = standoff(&["run", "--run", "bad id!"], None);
    assert_eq!(out.status.code(), Some(INVALID));
    let out = standoff(&["check", "/nonexistent/x.toml"], None);
    assert_eq!(out.status.code(), Some(INVALID));
}

/// A run directory that does not exist, or an output directory that cannot be written, is bad
/// input (2) named in one line, not an internal failure (1); nothing is spawned.
#[test]
fn missing_and_unwritable_directories_are_invalid_input() {
    for cmd in ["report", "plot"] {
        let out = standoff(&[cmd, "/nonexistent/run-dir"], None);
        assert_eq!(out.status.code(), Some(INVALID), "{cmd}");
        let err = String::from_utf8_lossy(&out.stderr);
        assert!(
            err.contains("/nonexistent/run-dir") && err.lines().count() == 1,
            "{cmd}: {err}"
        );
    }
    let out = standoff(&["run", "--out", "/proc/standoff-cannot-write-here", "--quiet"], None);
    assert_eq!(out.status.code(), Some(INVALID));
    assert!(String::from_utf8_lossy(&out.stderr).contains("--out"));
}

/// `docs/cli.md` lists exactly the one exit-code table every process uses.
#[test]
fn the_exit_code_table_of_the_docs_is_the_code_s() {
    use standoff_protocol::exit::Exit;
    let doc = std::fs::read_to_string(concat!(env!("CARGO_MANIFEST_DIR"), "/../docs/cli.md")).expect("docs/cli.md");
    let section = doc.split("## Exit codes").nth(1).expect("an exit-code section");
    let rows: Vec<(i32, String)> = section
        .lines()
        .filter_map(|l| {
            let cells: Vec<&str> = l.split('|').map(str::trim).collect();
            (cells.len() == 4).then(|| cells[1].parse().ok().map(|c| (c, cells[2].to_owned())))?
        })
        .collect();
    let want: Vec<(i32, String)> = Exit::ALL.iter().map(|e| (e.code(), e.meaning().to_owned())).collect();
    assert_eq!(rows, want);
}
