//! A run's MCAP recording reads back with the mcap crate and holds every message type.

use std::collections::BTreeMap;
use std::process::Command;

#[test]
fn mcap_recording_has_every_channel() {
    let dir = tempfile::tempdir().unwrap();
    let out = dir.path().join("run");
    let run = format!("mcap{}", std::process::id());
    let st = Command::new(env!("CARGO_BIN_EXE_standoff"))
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
    for m in mcap::MessageStream::new(&bytes).unwrap() {
        let m = m.unwrap();
        assert_eq!(m.channel.message_encoding, "json");
        let schema = m.channel.schema.as_ref().expect("every channel has a schema");
        assert_eq!(schema.encoding, "jsonschema");
        let v: serde_json::Value = serde_json::from_slice(&m.data).expect("JSON payload");
        assert!(v.is_object());
        *per_topic.entry(m.channel.topic.clone()).or_default() += 1;
        last_time = last_time.max(m.log_time);
    }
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
