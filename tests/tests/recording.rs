//! A run's MCAP recording reads back with the mcap crate and holds every message type; its
//! telemetry rows (CDR) carry what `telemetry.csv` does.

mod common;

use std::collections::BTreeMap;
use std::process::Command;

#[test]
fn mcap_recording_has_every_channel() {
    let dir = tempfile::tempdir().unwrap();
    let out = dir.path().join("run");
    let run = format!("mcap{}", std::process::id());
    let st = Command::new(common::standoff_bin())
        .args([
            "run",
            "--quiet",
            "--no-plots",
            "--duration",
            "60",
            "--fault",
            "30:kill:estimator",
            "--run",
            &run,
            "--out",
        ])
        .arg(&out)
        .status()
        .unwrap();
    assert!(st.success());
    let bytes = std::fs::read(out.join("run.mcap")).unwrap();
    let mut per_topic: BTreeMap<String, usize> = BTreeMap::new();
    let mut last_time = 0u64;
    // (step, agent, x) of every telemetry row, as the recording has them.
    let mut rows: Vec<(u64, u32, f64)> = Vec::new();
    for m in mcap::MessageStream::new(&bytes).unwrap() {
        let m = m.unwrap();
        let schema = m.channel.schema.as_ref().expect("every channel has a schema");
        if m.channel.topic == "/telemetry" {
            assert_eq!(m.channel.message_encoding, "cdr");
            assert_eq!(schema.encoding, "omgidl");
            assert_eq!(schema.name, "standoff::TelemetryRow");
            assert_eq!(&schema.data[..], standoff_launch::mcap_log::TELEMETRY_IDL.as_bytes());
            assert_eq!(m.data.len(), standoff_launch::mcap_log::TELEMETRY_CDR_LEN);
            // Little-endian CDR: step at 0, t at 8, agent at 16, alive at 20, pose[0] at 24,
            // after the 4-byte encapsulation header.
            let d = &m.data[4..];
            let u64_at = |o: usize| u64::from_le_bytes(d[o..o + 8].try_into().unwrap());
            let step = u64_at(0);
            let agent = u32::from_le_bytes(d[16..20].try_into().unwrap());
            let x = f64::from_bits(u64_at(24));
            assert_eq!(m.log_time, (f64::from_bits(u64_at(8)) * 1e9).round() as u64);
            rows.push((step, agent, x));
        } else {
            assert_eq!(m.channel.message_encoding, "json");
            assert_eq!(schema.encoding, "jsonschema");
            let v: serde_json::Value = serde_json::from_slice(&m.data).expect("JSON payload");
            assert!(v.is_object());
        }
        *per_topic.entry(m.channel.topic.clone()).or_default() += 1;
        last_time = last_time.max(m.log_time);
    }
    // The same rows as telemetry.csv, in its order.
    let mut csv_rows = Vec::new();
    let mut rd = csv::Reader::from_path(out.join("telemetry.csv")).unwrap();
    let h = rd.headers().unwrap().clone();
    let col = |name: &str| h.iter().position(|c| c == name).unwrap();
    let (cs, ca, cx) = (col("step"), col("agent"), col("x"));
    for rec in rd.records() {
        let rec = rec.unwrap();
        csv_rows.push((
            rec[cs].parse::<u64>().unwrap(),
            rec[ca].parse::<u32>().unwrap(),
            rec[cx].parse::<f64>().unwrap(),
        ));
    }
    assert_eq!(rows, csv_rows);
    for topic in ["/telemetry", "/track", "/events", "/tick", "/scenario"] {
        assert!(
            per_topic.get(topic).copied().unwrap_or(0) > 0,
            "no {topic} in {per_topic:?}"
        );
    }
    // Two agents, 61 steps: every telemetry row is in the recording.
    assert_eq!(per_topic["/telemetry"], 2 * 61);
    assert_eq!(last_time, 60_000_000_000);
}
