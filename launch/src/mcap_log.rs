//! The MCAP recording of a run (`RUN_DIR/run.mcap`): one channel per message type the recorder
//! receives, JSON-encoded with a JSON Schema each, so Foxglove and the mcap tools open it.
//!
//! Log times are the *simulated* time in nanoseconds (deterministic, and what a timeline of a
//! simulation should show). Uncompressed: the compression features build C libraries.

use std::collections::BTreeMap;
use std::fs::File;
use std::io::BufWriter;
use std::path::Path;

use anyhow::{Context, Result};
use serde::Serialize;

/// Topics written, with their schema names.
pub const TOPICS: &[(&str, &str)] = &[
    ("/telemetry", "standoff.TelemetryRow"),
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

fn schema(name: &str) -> serde_json::Value {
    let int = serde_json::json!({ "type": "integer" });
    let props = match name {
        "standoff.TelemetryRow" => serde_json::json!({
            "step": int, "t": num(), "agent": int, "alive": int,
            "pose": arr(3, num()), "u": arr(2, num()), "target": arr(4, num()), "est": arr(4, num()),
            "cov": arr(4, arr(4, num())), "m": arr(2, arr(2, num())), "phase": num(),
            "flags": int, "rejected": int, "fused": int, "_pad": int
        }),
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
        let path = dir.join("run.mcap");
        let f = File::create(&path).with_context(|| format!("creating {}", path.display()))?;
        let mut writer = mcap::Writer::new(BufWriter::with_capacity(1 << 20, f))?;
        let mut channels = BTreeMap::new();
        for (topic, name) in TOPICS {
            let s = serde_json::to_vec(&schema(name))?;
            let sid = writer.add_schema(name, "jsonschema", &s)?;
            let cid = writer.add_channel(sid, topic, "json", &BTreeMap::new())?;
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
        let channel_id = *self
            .channels
            .get(topic)
            .with_context(|| format!("no MCAP channel {topic}"))?;
        self.buf.clear();
        serde_json::to_writer(&mut self.buf, msg)?;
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
