//! The processes of a run as `/proc` shows them: what a driver (the soak) and the process tests
//! check is gone after a run, and what their watchdogs kill. Linux only, as the project is.

/// Every descendant of `pid` (children before grandchildren), from `/proc`.
pub fn descendants(pid: u32) -> Vec<u32> {
    let mut out = Vec::new();
    let mut todo = vec![pid];
    while let Some(p) = todo.pop() {
        let Ok(tasks) = std::fs::read_dir(format!("/proc/{p}/task")) else {
            continue;
        };
        for t in tasks.flatten() {
            let Ok(text) = std::fs::read_to_string(t.path().join("children")) else {
                continue;
            };
            for c in text.split_whitespace().filter_map(|c| c.parse::<u32>().ok()) {
                out.push(c);
                todo.push(c);
            }
        }
    }
    out
}

/// Pids of the other processes whose command line has `run` as one argument (a role's
/// `--run ID`), in order. Zombies have an empty command line and are someone else's to reap.
pub fn processes_of(run: &str) -> Vec<u32> {
    let me = std::process::id();
    let Ok(rd) = std::fs::read_dir("/proc") else {
        return Vec::new();
    };
    let mut out: Vec<u32> = rd
        .flatten()
        .filter_map(|e| {
            let pid = e.file_name().to_string_lossy().parse::<u32>().ok()?;
            let cmd = std::fs::read(e.path().join("cmdline")).ok()?;
            (pid != me && cmd.split(|&b| b == 0).any(|a| a == run.as_bytes())).then_some(pid)
        })
        .collect();
    out.sort_unstable();
    out
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_child_is_a_descendant_and_named_by_its_argument() {
        let tag = format!("procs-test-{}", std::process::id());
        // A shell that stays (`; :`) with the tag as its `$0`, one argument of its command line.
        let mut child = std::process::Command::new("sh")
            .args(["-c", "sleep 5; :", &tag])
            .spawn()
            .unwrap();
        assert!(descendants(std::process::id()).contains(&child.id()));
        // The child may not have exec'd its command line yet when spawn returns: wait for it.
        let t0 = std::time::Instant::now();
        let mut found = processes_of(&tag);
        while found.is_empty() && t0.elapsed() < std::time::Duration::from_secs(5) {
            std::thread::sleep(std::time::Duration::from_millis(10));
            found = processes_of(&tag);
        }
        child.kill().unwrap();
        child.wait().unwrap();
        assert_eq!(found, [child.id()]);
        assert!(processes_of(&tag).is_empty());
    }
}
