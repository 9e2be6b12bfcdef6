//! The MCAP recording of a run (`RUN_DIR/run.mcap`): one channel per message type the recorder
//! receives, each with its schema, so Foxglove and the mcap tools open it. Telemetry rows, N per
//! step, are CDR-encoded with an OMG IDL schema ([`TELEMETRY_IDL`]): serialising them as JSON
//! cost about 0.9 µs per row against 80 ns (`cargo bench -p standoff --bench recorder_row`)
//! and, at N = 16, 7 % of the swarm's step time (the recorder competes
//! for the same two cores; `docs/performance.md`). The other channels, a few messages per
//! step, are JSON with a JSON Schema.
//!
//! Log times are the *simulated* time in nanoseconds (deterministic, and what a timeline of a
//! simulation should show). Uncompressed: the compression features build C libraries.

use std::collections::BTreeMap;
use std::fs::File;
use std::io::BufWriter;
use std::path::Path;

use anyhow::{Context, Result};
use serde::Serialize;
use standoff_protocol::msg::TelemetryRow;

/// Topics written, with their schema names.
pub const TOPICS: &[(&str, &str)] = &[
    ("/telemetry", "standoff::TelemetryRow"),
    ("/track", "standoff.Track"),
    ("/events", "standoff.WorldEvent"),
    ("/tick", "standoff.Tick"),
    ("/scenario", "standoff.Scenario"),
];

fn num() -> serde_json::Value {
    serde_json::json!({ "type": ["number", "null"] })
}
fn arr(n: usize, inner: serde_json::Value) -> serde_json::Value {
    serde_json::json!({ "type": "array", "items": inner, "minItems": n, "maxItems": n })
}

/// The OMG IDL schema of the `/telemetry` channel: [`TelemetryRow`]'s fields in order, without
/// its padding. In CDR (XCDR1, little endian) every field then falls on its natural alignment,
/// so the encoding is the fields' little-endian bytes in order ([`telemetry_cdr`]).
pub const TELEMETRY_IDL: &str = "module standoff {
  struct TelemetryRow {
    unsigned long long step;
    double t;
    unsigned long agent;
    unsigned long alive;
    double pose[3];
    double u[2];
    double target[4];
    double est[4];
    double cov[4][4];
    double m[2][2];
    double phase;
    unsigned long flags;
    unsigned long rejected;
    unsigned long fused;
    unsigned long long team_step;
    double team[4];
    double team_cov[4][4];
  };
};
";

/// The CDR encapsulation header: plain CDR, little endian, no options.
const CDR_LE: [u8; 4] = [0x00, 0x01, 0x00, 0x00];

/// Bytes of one encoded row: the header and 480 bytes of fields (308, 4 of alignment before
/// `team_step`, then 168).
pub const TELEMETRY_CDR_LEN: usize = 4 + 480;

/// Appends the CDR encoding of `r` ([`TELEMETRY_IDL`]) to `out`.
pub fn telemetry_cdr(r: &TelemetryRow, out: &mut Vec<u8>) {
    out.extend_from_slice(&CDR_LE);
    out.extend_from_slice(&r.step.to_le_bytes());
    out.extend_from_slice(&r.t.to_le_bytes());
    out.extend_from_slice(&r.agent.to_le_bytes());
    out.extend_from_slice(&r.alive.to_le_bytes());
    let doubles = r
        .pose
        .iter()
        .chain(&r.u)
        .chain(&r.target)
        .chain(&r.est)
        .chain(r.cov.iter().flatten())
        .chain(r.m.iter().flatten())
        .chain(std::iter::once(&r.phase));
    for v in doubles {
        out.extend_from_slice(&v.to_le_bytes());
    }
    for v in [r.flags, r.rejected, r.fused] {
        out.extend_from_slice(&v.to_le_bytes());
    }
    // CDR aligns `team_step` to 8 bytes from the start of the data.
    out.extend_from_slice(&[0; 4]);
    out.extend_from_slice(&r.team_step.to_le_bytes());
    for v in r.team.iter().chain(r.team_cov.iter().flatten()) {
        out.extend_from_slice(&v.to_le_bytes());
    }
}

fn schema(name: &str) -> serde_json::Value {
    let int = serde_json::json!({ "type": "integer" });
    let props = match name {
        "standoff.Track" => serde_json::json!({
            "step": int, "sender": int, "fused": int, "mean": arr(4, num()), "cov": arr(4, arr(4, num()))
        }),
        "standoff.WorldEvent" => serde_json::json!({
            "step": int, "t": num(), "kind": int, "node": int, "fault": int, "detail": int
        }),
        "standoff.Tick" => serde_json::json!({
            "step": int, "t": num(), "kind": int, "n_agents": int, "alive_mask": int,
            "contributor_mask": int, "sender": int, "reason": int
        }),
        _ => serde_json::json!({}),
    };
    serde_json::json!({ "title": name, "type": "object", "properties": props })
}

/// An open MCAP recording.
pub struct McapLog {
    writer: mcap::Writer<BufWriter<File>>,
    channels: BTreeMap<&'static str, u16>,
    sequence: u32,
    /// One message's JSON, reused.
    buf: Vec<u8>,
}

impl McapLog {
    /// Creates `dir/run.mcap` with every channel declared.
    ///
    /// # Errors
    /// File and MCAP errors.
    pub fn create(dir: &Path) -> Result<Self> {
        Self::create_at(&dir.join("run.mcap"))
    }

    /// Creates the recording `path` with every channel declared.
    ///
    /// # Errors
    /// File and MCAP errors.
    pub fn create_at(path: &Path) -> Result<Self> {
        let f = File::create(path).with_context(|| format!("creating {}", path.display()))?;
        let mut writer = mcap::Writer::new(BufWriter::with_capacity(1 << 20, f))?;
        let mut channels = BTreeMap::new();
        for (topic, name) in TOPICS {
            let cid = if *topic == "/telemetry" {
                let sid = writer.add_schema(name, "omgidl", TELEMETRY_IDL.as_bytes())?;
                writer.add_channel(sid, topic, "cdr", &BTreeMap::new())?
            } else {
                let s = serde_json::to_vec(&schema(name))?;
                let sid = writer.add_schema(name, "jsonschema", &s)?;
                writer.add_channel(sid, topic, "json", &BTreeMap::new())?
            };
            channels.insert(*topic, cid);
        }
        Ok(Self {
            writer,
            channels,
            sequence: 0,
            buf: Vec::with_capacity(4096),
        })
    }

    /// Writes one message on `topic` at simulated time `t` (s).
    ///
    /// # Errors
    /// Serialisation and MCAP errors; an unknown topic.
    pub fn write<T: Serialize>(&mut self, topic: &str, t: f64, msg: &T) -> Result<()> {
        if topic == "/telemetry" {
            anyhow::bail!("/telemetry is CDR: use McapLog::write_telemetry");
        }
        self.buf.clear();
        serde_json::to_writer(&mut self.buf, msg)?;
        self.write_buf(topic, t)
    }

    /// Writes one telemetry row on `/telemetry`, CDR-encoded ([`telemetry_cdr`]).
    ///
    /// # Errors
    /// MCAP errors.
    pub fn write_telemetry(&mut self, r: &TelemetryRow) -> Result<()> {
        self.buf.clear();
        telemetry_cdr(r, &mut self.buf);
        self.write_buf("/telemetry", r.t)
    }

    /// Writes `self.buf` as the next message on `topic` at simulated time `t` (s).
    fn write_buf(&mut self, topic: &str, t: f64) -> Result<()> {
        let channel_id = *self
            .channels
            .get(topic)
            .with_context(|| format!("no MCAP channel {topic}"))?;
        self.sequence += 1;
        let time = if t.is_finite() && t >= 0.0 {
            (t * 1e9).round() as u64
        } else {
            0
        };
        let header = mcap::records::MessageHeader {
            channel_id,
            sequence: self.sequence,
            log_time: time,
            publish_time: time,
        };
        self.writer.write_to_known_channel(&header, &self.buf)?;
        Ok(())
    }

    /// Writes the summary section and closes the file.
    ///
    /// # Errors
    /// MCAP errors.
    pub fn finish(mut self) -> Result<()> {
        self.writer.finish()?;
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// Every value of `v` (a number or nested arrays of numbers), in order.
    fn numbers(v: &serde_json::Value, out: &mut Vec<serde_json::Value>) {
        match v {
            serde_json::Value::Array(a) => a.iter().for_each(|x| numbers(x, out)),
            x => out.push(x.clone()),
        }
    }

    /// The encoding read back by a second formulation: the IDL's declarations, in order, with
    /// CDR's alignment rule (each value on a multiple of its size), against serde's view of the
    /// same row (its field names are the IDL's).
    #[test]
    fn telemetry_cdr_follows_its_idl_field_by_field() {
        let mut k = 0.0;
        let mut next = || {
            k += 1.0;
            k * 1.25 - 100.0
        };
        let row = TelemetryRow {
            step: 123_456_789_012,
            t: next(),
            agent: 7,
            alive: 1,
            pose: [next(), next(), next()],
            u: [next(), next()],
            target: [next(), next(), next(), next()],
            est: [next(), next(), next(), next()],
            cov: [[next(), next(), next(), next()]; 4].map(|r| r.map(|v| v + next())),
            m: [[next(), next()], [next(), next()]],
            phase: next(),
            flags: 3,
            rejected: 4_000_000_000,
            fused: 5,
            _pad: 0xdead_beef,
            team_step: 123_456_789_011,
            team: [next(), next(), next(), next()],
            team_cov: [[next(), next(), next(), next()]; 4].map(|r| r.map(|v| v - next())),
        };
        let mut buf = Vec::new();
        telemetry_cdr(&row, &mut buf);
        assert_eq!(buf.len(), TELEMETRY_CDR_LEN);
        assert_eq!(buf[..4], CDR_LE);
        let data = &buf[4..];
        let json = serde_json::to_value(row).unwrap();
        let mut off = 0usize;
        let mut fields = 0;
        for decl in TELEMETRY_IDL
            .lines()
            .map(str::trim)
            .filter(|l| l.ends_with(';') && !l.starts_with('}'))
        {
            let (ty, rest) = decl.trim_end_matches(';').rsplit_once(' ').unwrap();
            let mut parts = rest.split('[');
            let name = parts.next().unwrap();
            let count: usize = parts
                .map(|d| d.trim_end_matches(']').parse::<usize>().unwrap())
                .product();
            let mut want = Vec::new();
            numbers(&json[name], &mut want);
            assert_eq!(want.len(), count, "{name}");
            let size = match ty {
                "double" | "unsigned long long" => 8,
                "unsigned long" => 4,
                other => panic!("type {other}"),
            };
            for w in want {
                off = off.next_multiple_of(size);
                let bytes = &data[off..off + size];
                match ty {
                    "double" => assert_eq!(
                        f64::from_le_bytes(bytes.try_into().unwrap()),
                        w.as_f64().unwrap(),
                        "{name}"
                    ),
                    "unsigned long" => assert_eq!(
                        u64::from(u32::from_le_bytes(bytes.try_into().unwrap())),
                        w.as_u64().unwrap(),
                        "{name}"
                    ),
                    _ => assert_eq!(
                        u64::from_le_bytes(bytes.try_into().unwrap()),
                        w.as_u64().unwrap(),
                        "{name}"
                    ),
                }
                off += size;
            }
            fields += 1;
        }
        assert_eq!(fields, 17, "every field but the padding");
        assert_eq!(off, data.len(), "nothing after the last field");
    }
}
