//! The README's sample output is what the command prints: the README's first command runs the
//! paper scenario (`standoff run`, figures included), and its sample, marked in `README.md` by
//! the comment [`MARKER`] before the fenced block, must equal the run's standard error (where
//! the launcher prints its report) line for line. Only what legitimately varies between runs is
//! masked on both sides: the run id, the output directory and the wall time.

mod common;

use std::time::Duration;

use common::*;

/// The comment in `README.md` that precedes the sample's fenced block.
const MARKER: &str = "<!-- sample: what `standoff run` prints";

/// The fenced block after [`MARKER`] in `README.md`.
fn readme_sample() -> Vec<String> {
    let path = concat!(env!("CARGO_MANIFEST_DIR"), "/../README.md");
    let text = std::fs::read_to_string(path).unwrap_or_else(|e| panic!("{path}: {e}"));
    let mut lines = text.lines().skip_while(|l| !l.starts_with(MARKER));
    assert!(lines.next().is_some(), "README.md has no line starting with {MARKER:?}");
    let fence = lines.next().unwrap_or_default();
    assert_eq!(
        fence, "```",
        "README.md: the sample's fenced block must follow {MARKER:?}"
    );
    let sample: Vec<String> = lines.take_while(|l| *l != "```").map(str::to_owned).collect();
    assert!(!sample.is_empty(), "README.md: the sample after {MARKER:?} is empty");
    sample
}

/// `line` with the parts that vary from run to run replaced by placeholders: the run id (the
/// word after a leading `run ` or `standoff: run `), the output directory (after ` -> `) and
/// the wall time (`wall time 0.63 s`).
fn mask(line: &str) -> String {
    let mut out = line.to_owned();
    for prefix in ["standoff: run ", "run "] {
        if let Some(rest) = out.strip_prefix(prefix) {
            let end = rest.find([':', ' ']).unwrap_or(rest.len());
            out = format!("{prefix}<run id>{}", &rest[end..]);
            break;
        }
    }
    if let Some(i) = out.find(" -> ") {
        out.truncate(i);
        out.push_str(" -> <dir>");
    }
    if let Some(i) = out.find("wall time ") {
        let rest = &out[i + "wall time ".len()..];
        let end = rest.find(" s").unwrap_or(rest.len());
        out = format!("{}wall time <t>{}", &out[..i], &rest[end..]);
    }
    out
}

#[test]
fn mask_hides_only_the_run_id_the_directory_and_the_wall_time() {
    assert_eq!(
        mask("standoff: run r1x2: paper (2 agents, 300 s simulated) -> runs/r1x2"),
        "standoff: run <run id>: paper (2 agents, 300 s simulated) -> <dir>"
    );
    assert_eq!(
        mask("run t9readme0 (paper, latency 1): finished after 301 steps, wall time 12.5 s"),
        "run <run id> (paper, latency 1): finished after 301 steps, wall time <t> s"
    );
    let row = "agent:0  ok              315.2       0.0       37.5      22.2      2.33   -0.017";
    assert_eq!(mask(row), row);
}

#[test]
fn readme_sample_is_what_the_paper_run_prints() {
    let sample = readme_sample();
    let tmp = tempdir();
    let run = run_id("readme");
    let dir = tmp.path().join(&run);
    let dir_s = dir.display().to_string();
    let out = wait_with_watchdog(
        spawn(&["run", "--run", &run, "--out", &dir_s]),
        Duration::from_secs(180),
    );
    let res = RunResult::from_output(run.clone(), dir, &out);
    assert_no_leftovers(&run);
    res.assert_ok();
    // The first line is progress on stderr, the table the result on stdout.
    let stdout = String::from_utf8_lossy(&res.stdout);
    let printed: Vec<String> = res.stderr.lines().chain(stdout.lines()).map(mask).collect();
    let expected: Vec<String> = sample.iter().map(|l| mask(l)).collect();
    assert_eq!(
        printed, expected,
        "README.md's sample differs from what `standoff run` prints; the run printed:\n{}{stdout}",
        res.stderr
    );
    assert_eq!(res.stderr.lines().count(), 1, "only the progress line is on stderr");
}
