//! The exit codes of every `standoff` process: the launcher, each role, and the lab's drivers.
//!
//! One table, so that no number means two things: a role's code reaches the launcher, which
//! maps it by name ([`Exit::from_code`]) to its own outcome, and `docs/cli.md` lists the same
//! table (a test in `launch/tests/cli.rs` holds the doc to [`Exit::ALL`]).

/// An exit code with a meaning shared by every process.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
#[repr(i32)]
pub enum Exit {
    /// Success: the run (or the role's part of it) ended as planned.
    Ok = 0,
    /// An unexpected internal failure (the message is on stderr).
    Failure = 1,
    /// Invalid scenario, command line or input file; nothing was spawned.
    Invalid = 2,
    /// iceoryx2 refused something (a service, port or node).
    Ipc = 3,
    /// A role did not start or announce itself in time.
    Startup = 4,
    /// Interrupted by SIGINT or SIGTERM; files were flushed.
    Interrupted = 5,
    /// Every agent was lost before the end.
    NoAgents = 6,
    /// A role crashed, or the world vanished before the end.
    RoleFailed = 7,
    /// A role found no world for its run within its wait limit, or the world vanished.
    WorldLost = 8,
    /// The recorder died: the world stopped the run early, and the launcher completed the
    /// files it had written (outcome `recorder_lost`).
    RecorderLost = 9,
}

impl Exit {
    /// Every code, in numeric order.
    pub const ALL: [Exit; 10] = [
        Exit::Ok,
        Exit::Failure,
        Exit::Invalid,
        Exit::Ipc,
        Exit::Startup,
        Exit::Interrupted,
        Exit::NoAgents,
        Exit::RoleFailed,
        Exit::WorldLost,
        Exit::RecorderLost,
    ];

    /// The number the process exits with.
    pub const fn code(self) -> i32 {
        self as i32
    }

    /// The exit whose number is `code`, if it is one of the table's.
    pub fn from_code(code: i32) -> Option<Exit> {
        Exit::ALL.into_iter().find(|e| e.code() == code)
    }

    /// What the code means, as `docs/cli.md` says it.
    pub const fn meaning(self) -> &'static str {
        match self {
            Exit::Ok => "success",
            Exit::Failure => "unexpected internal failure (message on stderr)",
            Exit::Invalid => "invalid scenario, command line or input; nothing was spawned",
            Exit::Ipc => "iceoryx2 failure",
            Exit::Startup => "a role did not start or announce itself in time",
            Exit::Interrupted => "interrupted (Ctrl-C / SIGTERM): the swarm was stopped, files flushed",
            Exit::NoAgents => "every agent was lost",
            Exit::RoleFailed => "a role crashed or the world vanished before the end",
            Exit::WorldLost => "a role found no world for its run in time, or lost it",
            Exit::RecorderLost => "the recorder died: the run stopped early, its files were completed",
        }
    }
}

impl From<Exit> for i32 {
    fn from(e: Exit) -> i32 {
        e.code()
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn every_number_has_one_meaning() {
        for (i, e) in Exit::ALL.iter().enumerate() {
            assert_eq!(e.code(), i as i32, "ALL is in numeric order without gaps");
            assert_eq!(Exit::from_code(e.code()), Some(*e));
        }
        assert_eq!(Exit::from_code(-1), None);
        assert_eq!(Exit::from_code(Exit::ALL.len() as i32), None);
    }
}
