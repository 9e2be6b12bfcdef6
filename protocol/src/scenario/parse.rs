//! Stage 1 of the scenario: the TOML document walked by hand, so that *every* unknown key,
//! wrong type and malformed value is reported with its TOML path (serde's derive stops at the
//! first error), with the paper's defaults filled in; and the `--fault` spec parser. Stage 2 is
//! [`Scenario::validate`].

use super::*;

/// Parses and validates a scenario (both stages).
///
/// # Errors
/// [`ScenarioError`] with every issue of both stages ([`with_stage_two`]).
pub fn load(text: &str) -> Result<Scenario, ScenarioError> {
    let (s, issues) = parse_all(text)?;
    with_stage_two(s, issues)
}

/// Stage 2 on a scenario whose stage 1 found `issues` (its bad values replaced by defaults):
/// the scenario when neither stage found anything, else every issue of stage 1 and those of
/// stage 2 at other paths (a value stage 1 refused is not blamed twice), so one `check`
/// reports a typo and a negative sigma in the same file together.
///
/// # Errors
/// [`ScenarioError`] with those issues.
pub fn with_stage_two(s: Scenario, mut issues: Vec<Issue>) -> Result<Scenario, ScenarioError> {
    if let Err(e) = s.validate() {
        let more: Vec<Issue> = e
            .issues
            .into_iter()
            .filter(|i| !issues.iter().any(|j| j.path == i.path))
            .collect();
        issues.extend(more);
    }
    if issues.is_empty() {
        Ok(s)
    } else {
        Err(ScenarioError { issues })
    }
}

/// Stage 1: TOML syntax, unknown keys, types and enumerations, with defaults filled in.
///
/// # Errors
/// [`ScenarioError`] with every issue found.
pub fn parse(text: &str) -> Result<Scenario, ScenarioError> {
    match parse_all(text)? {
        (s, issues) if issues.is_empty() => Ok(s),
        (_, issues) => Err(ScenarioError { issues }),
    }
}

/// Stage 1 without stopping at its issues: the scenario with every bad value replaced by its
/// default, and the issues found. `Err` only when the text is not TOML.
///
/// # Errors
/// [`ScenarioError`] with the TOML syntax error.
pub fn parse_all(text: &str) -> Result<(Scenario, Vec<Issue>), ScenarioError> {
    let doc: toml::Table = match text.parse() {
        Ok(d) => d,
        Err(e) => {
            let msg = e.to_string().lines().next().unwrap_or("invalid TOML").to_owned();
            return Err(ScenarioError {
                issues: vec![Issue {
                    path: "<file>".into(),
                    message: msg,
                }],
            });
        }
    };
    let mut r = Reader::default();
    let root = &doc;
    let name = r.string(root, "", "name", "custom");
    let seed = r.uint(root, "", "seed", 1);
    let duration = r.float(root, "", "duration", 300.0);
    let ts = r.float(root, "", "ts", 1.0);
    let substeps = r.uint(root, "", "substeps", 10).min(u64::from(u32::MAX)) as u32;
    let empty = toml::Table::new();
    let t = r.table(root, "", "target", &empty);
    let target = Target {
        position: r.vec2(t, "target", "position", [0.0, 0.0]),
        velocity: r.vec2(t, "target", "velocity", [10.0, 0.0]),
        q: r.float(t, "target", "q", 0.0),
        turn_rate_deg: r.float(t, "target", "turn_rate_deg", 0.0),
    };
    r.unknown(t, "target", &["position", "velocity", "q", "turn_rate_deg"]);
    let w = r.table(root, "", "wind", &empty);
    let wind = Wind {
        velocity: r.vec2(w, "wind", "velocity", [0.0, 0.0]),
    };
    r.unknown(w, "wind", &["velocity"]);
    let s = r.table(root, "", "sensor", &empty);
    let sensor = Sensor {
        model: r.choice(
            s,
            "sensor",
            "model",
            SensorKind::RangeBearing,
            &[
                ("range_bearing", SensorKind::RangeBearing),
                ("bearing", SensorKind::Bearing),
                ("range", SensorKind::Range),
            ],
        ),
        sigma_range: r.float(s, "sensor", "sigma_range", 200.0),
        sigma_bearing_deg: r.float(s, "sensor", "sigma_bearing_deg", 5.0),
        negative_range: r.choice(
            s,
            "sensor",
            "negative_range",
            NegativeRangePolicy::Keep,
            &[
                ("keep", NegativeRangePolicy::Keep),
                ("clamp", NegativeRangePolicy::Clamp),
                ("drop_range", NegativeRangePolicy::DropRange),
            ],
        ),
    };
    r.unknown(
        s,
        "sensor",
        &["model", "sigma_range", "sigma_bearing_deg", "negative_range"],
    );
    let e = r.table(root, "", "estimator", &empty);
    let default_fusion = if sensor.model == SensorKind::RangeBearing {
        FusionForm::TwoStep
    } else {
        FusionForm::Ekf
    };
    let estimator = Estimator {
        q: r.float(e, "estimator", "q", 1.0),
        n_sigma: r.float(e, "estimator", "n_sigma", 3.0),
        fusion: r.choice(
            e,
            "estimator",
            "fusion",
            default_fusion,
            &[("two_step", FusionForm::TwoStep), ("ekf", FusionForm::Ekf)],
        ),
        crlb_at: r.choice(
            e,
            "estimator",
            "crlb_at",
            CrlbAt::Predicted,
            &[
                ("predicted", CrlbAt::Predicted),
                ("own_inverse", CrlbAt::OwnInverse),
                ("converted", CrlbAt::Converted),
            ],
        ),
        init_sigma_v: r.float(e, "estimator", "init_sigma_v", 20.0),
        prior_sigma: r.float(e, "estimator", "prior_sigma", 500.0),
        prior_position: r.vec2(e, "estimator", "prior_position", target.position),
        track_exchange: r.boolean(e, "estimator", "track_exchange", true),
    };
    r.unknown(
        e,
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
    );
    let g = r.table(root, "", "guidance", &empty);
    let guidance = Guidance {
        standoff: r.float(g, "guidance", "standoff", 300.0),
        lambda: r.float(g, "guidance", "lambda", 0.5),
        k: r.float(g, "guidance", "k", 5.0),
        feedforward: r.choice(
            g,
            "guidance",
            "feedforward",
            FeedForwardKind::Analytic,
            &[
                ("analytic", FeedForwardKind::Analytic),
                ("numeric", FeedForwardKind::Numeric),
                ("none", FeedForwardKind::None),
            ],
        ),
        pattern: r.choice(
            g,
            "guidance",
            "pattern",
            PatternKind::Paper,
            &[("paper", PatternKind::Paper), ("guaranteed", PatternKind::Guaranteed)],
        ),
    };
    r.unknown(g, "guidance", &["standoff", "lambda", "k", "feedforward", "pattern"]);
    let cm = r.table(root, "", "comms", &empty);
    let latency = r.uint(cm, "comms", "latency", 1);
    let comms = Comms {
        latency: u32::try_from(latency).unwrap_or(u32::MAX),
    };
    r.unknown(cm, "comms", &["latency"]);
    let tm = r.table(root, "", "timing", &empty);
    let timing = Timing {
        mode: r.choice(
            tm,
            "timing",
            "mode",
            TimeMode::Lockstep,
            &[("lockstep", TimeMode::Lockstep), ("realtime", TimeMode::Realtime)],
        ),
        realtime_factor: r.float(tm, "timing", "realtime_factor", 1.0),
        deadline_ms: r.uint(tm, "timing", "deadline_ms", 2000),
        startup_ms: r.uint(tm, "timing", "startup_ms", 20000),
    };
    r.unknown(tm, "timing", &["mode", "realtime_factor", "deadline_ms", "startup_ms"]);
    let mut agents = Vec::new();
    for (i, a) in r.array_of_tables(root, "agents").into_iter().enumerate() {
        let p = format!("agents[{i}]");
        let d = default_agent();
        agents.push(AgentSpec {
            position: r.vec2(a, &p, "position", d.position),
            heading_deg: r.float(a, &p, "heading_deg", d.heading_deg),
            v0: r.float(a, &p, "v0", d.v0),
            v_min: r.float(a, &p, "v_min", d.v_min),
            v_max: r.float(a, &p, "v_max", d.v_max),
            omega_max: r.float(a, &p, "omega_max", d.omega_max),
        });
        r.unknown(a, &p, &["position", "heading_deg", "v0", "v_min", "v_max", "omega_max"]);
    }
    let mut faults = Vec::new();
    for (i, f) in r.array_of_tables(root, "faults").into_iter().enumerate() {
        let p = format!("faults[{i}]");
        let at = r.required_float(f, &p, "at");
        let action = r.choice(
            f,
            &p,
            "action",
            FaultAction::Kill,
            &[
                ("kill", FaultAction::Kill),
                ("restart", FaultAction::Restart),
                ("stop", FaultAction::Stop),
                ("continue", FaultAction::Continue),
                ("drop", FaultAction::Drop),
            ],
        );
        let node = r.node(f, &p, "node");
        faults.push(Fault {
            at,
            action,
            node,
            share: r.float(f, &p, "share", 0.2),
            duration: r.float(f, &p, "duration", 100.0),
        });
        r.unknown(f, &p, &["at", "action", "node", "share", "duration"]);
        if action != FaultAction::Drop {
            // A kill, stop, continue or restart that named them would silently ignore them.
            for key in ["share", "duration"].into_iter().filter(|k| f.contains_key(*k)) {
                r.bad(join(&p, key), "applies only to a drop".into());
            }
        }
    }
    r.unknown(
        root,
        "",
        &[
            "name",
            "seed",
            "duration",
            "ts",
            "substeps",
            "target",
            "wind",
            "sensor",
            "estimator",
            "guidance",
            "comms",
            "timing",
            "agents",
            "faults",
        ],
    );
    let s = Scenario {
        name,
        seed,
        duration,
        ts,
        substeps,
        target,
        wind,
        sensor,
        estimator,
        guidance,
        agents,
        faults,
        comms,
        timing,
    };
    Ok((s, r.issues))
}

/// Parses a `--fault` command-line spec: `AT:ACTION:NODE[:SHARE:DURATION]`, e.g.
/// `120:kill:agent:2`, `50:kill:estimator`, `80:kill:recorder`, `60:drop:agent:1:0.2:100`.
///
/// # Errors
/// A message naming the malformed part.
pub fn parse_fault_spec(spec: &str) -> Result<Fault, String> {
    let parts: Vec<&str> = spec.split(':').collect();
    if parts.len() < 3 {
        return Err(format!("--fault {spec:?}: expected AT:ACTION:NODE[:SHARE:DURATION]"));
    }
    let at: f64 = parts[0]
        .parse()
        .map_err(|_| format!("--fault {spec:?}: AT {:?} is not a number", parts[0]))?;
    let action = match parts[1] {
        "kill" => FaultAction::Kill,
        "restart" => FaultAction::Restart,
        "stop" => FaultAction::Stop,
        "continue" => FaultAction::Continue,
        "drop" => FaultAction::Drop,
        other => {
            return Err(format!(
                "--fault {spec:?}: unknown action {other:?} (kill|restart|stop|continue|drop)"
            ));
        }
    };
    let (node_text, rest) = if parts[2] == "agent" && parts.len() >= 4 {
        (format!("agent:{}", parts[3]), &parts[4..])
    } else {
        (parts[2].to_owned(), &parts[3..])
    };
    let node: NodeRef = node_text.parse().map_err(|e| format!("--fault {spec:?}: {e}"))?;
    if action != FaultAction::Drop && !rest.is_empty() {
        return Err(format!(
            "--fault {spec:?}: SHARE:DURATION: only a drop has them; a {} takes AT:{}:NODE",
            parts[1], parts[1]
        ));
    }
    if rest.len() > 2 {
        return Err(format!(
            "--fault {spec:?}: {} parts after NODE; a drop takes at most SHARE:DURATION",
            rest.len()
        ));
    }
    let num = |i: usize, d: f64| -> Result<f64, String> {
        rest.get(i).map_or(Ok(d), |s| {
            s.parse()
                .map_err(|_| format!("--fault {spec:?}: {s:?} is not a number"))
        })
    };
    Ok(Fault {
        at,
        action,
        node,
        share: num(0, 0.2)?,
        duration: num(1, 100.0)?,
    })
}

/// Collects issues while reading a TOML document.
#[derive(Default)]
struct Reader {
    issues: Vec<Issue>,
}

/// The TOML path of `key` in the table at `prefix`. A key that is not bare (empty, or with a
/// character other than `A-Za-z0-9_-`) is quoted and escaped, so the path says which key it
/// is (`sensor."a.b"` is not `sensor.a.b`) and an issue stays one line whatever the key holds.
fn join(prefix: &str, key: &str) -> String {
    let bare = !key.is_empty() && key.chars().all(|c| c.is_ascii_alphanumeric() || c == '_' || c == '-');
    let key = if bare { key.to_owned() } else { format!("{key:?}") };
    if prefix.is_empty() {
        key
    } else {
        format!("{prefix}.{key}")
    }
}

fn type_name(v: &toml::Value) -> &'static str {
    match v {
        toml::Value::String(_) => "a string",
        toml::Value::Integer(_) => "an integer",
        toml::Value::Float(_) => "a float",
        toml::Value::Boolean(_) => "a boolean",
        toml::Value::Datetime(_) => "a datetime",
        toml::Value::Array(_) => "an array",
        toml::Value::Table(_) => "a table",
    }
}

impl Reader {
    fn bad(&mut self, path: String, message: String) {
        self.issues.push(Issue { path, message });
    }

    fn as_f64(v: &toml::Value) -> Option<f64> {
        match v {
            toml::Value::Float(f) => Some(*f),
            toml::Value::Integer(i) => Some(*i as f64),
            _ => None,
        }
    }

    fn float(&mut self, t: &toml::Table, prefix: &str, key: &str, default: f64) -> f64 {
        match t.get(key) {
            None => default,
            Some(v) => Self::as_f64(v).unwrap_or_else(|| {
                self.bad(join(prefix, key), format!("expected a number, found {}", type_name(v)));
                default
            }),
        }
    }

    fn required_float(&mut self, t: &toml::Table, prefix: &str, key: &str) -> f64 {
        if t.contains_key(key) {
            self.float(t, prefix, key, f64::NAN)
        } else {
            self.bad(join(prefix, key), "is required".into());
            f64::NAN
        }
    }

    fn uint(&mut self, t: &toml::Table, prefix: &str, key: &str, default: u64) -> u64 {
        match t.get(key) {
            None => default,
            Some(toml::Value::Integer(i)) if *i >= 0 => *i as u64,
            Some(v) => {
                self.bad(
                    join(prefix, key),
                    format!("expected a non-negative integer, found {}", type_name(v)),
                );
                default
            }
        }
    }

    fn boolean(&mut self, t: &toml::Table, prefix: &str, key: &str, default: bool) -> bool {
        match t.get(key) {
            None => default,
            Some(toml::Value::Boolean(b)) => *b,
            Some(v) => {
                self.bad(
                    join(prefix, key),
                    format!("expected true or false, found {}", type_name(v)),
                );
                default
            }
        }
    }

    fn string(&mut self, t: &toml::Table, prefix: &str, key: &str, default: &str) -> String {
        match t.get(key) {
            None => default.to_owned(),
            Some(toml::Value::String(s)) => s.clone(),
            Some(v) => {
                self.bad(join(prefix, key), format!("expected a string, found {}", type_name(v)));
                default.to_owned()
            }
        }
    }

    fn vec2(&mut self, t: &toml::Table, prefix: &str, key: &str, default: [f64; 2]) -> [f64; 2] {
        match t.get(key) {
            None => default,
            Some(toml::Value::Array(a)) if a.len() == 2 => match (Self::as_f64(&a[0]), Self::as_f64(&a[1])) {
                (Some(x), Some(y)) => [x, y],
                _ => {
                    self.bad(join(prefix, key), "expected two numbers [x, y]".into());
                    default
                }
            },
            Some(v) => {
                self.bad(
                    join(prefix, key),
                    format!("expected two numbers [x, y], found {}", type_name(v)),
                );
                default
            }
        }
    }

    fn choice<T: Copy>(&mut self, t: &toml::Table, prefix: &str, key: &str, default: T, options: &[(&str, T)]) -> T {
        let names: Vec<String> = options.iter().map(|(n, _)| format!("\"{n}\"")).collect();
        match t.get(key) {
            None => default,
            Some(toml::Value::String(s)) => match options.iter().find(|(n, _)| n == s) {
                Some((_, v)) => *v,
                None => {
                    self.bad(
                        join(prefix, key),
                        format!("unknown value {s:?}, expected one of {}", names.join(", ")),
                    );
                    default
                }
            },
            Some(v) => {
                self.bad(
                    join(prefix, key),
                    format!("expected one of {}, found {}", names.join(", "), type_name(v)),
                );
                default
            }
        }
    }

    fn node(&mut self, t: &toml::Table, prefix: &str, key: &str) -> NodeRef {
        match t.get(key) {
            None => {
                self.bad(
                    join(prefix, key),
                    "is required (\"agent:I\", \"estimator\" or \"recorder\")".into(),
                );
                NodeRef::Estimator
            }
            Some(toml::Value::String(s)) => s.parse().unwrap_or_else(|e: String| {
                self.bad(join(prefix, key), e);
                NodeRef::Estimator
            }),
            Some(v) => {
                self.bad(
                    join(prefix, key),
                    format!("expected a string like \"agent:1\", found {}", type_name(v)),
                );
                NodeRef::Estimator
            }
        }
    }

    fn table<'a>(&mut self, t: &'a toml::Table, prefix: &str, key: &str, empty: &'a toml::Table) -> &'a toml::Table {
        match t.get(key) {
            None => empty,
            Some(toml::Value::Table(tt)) => tt,
            Some(v) => {
                self.bad(
                    join(prefix, key),
                    format!("expected a table [{key}], found {}", type_name(v)),
                );
                empty
            }
        }
    }

    fn array_of_tables<'a>(&mut self, t: &'a toml::Table, key: &str) -> Vec<&'a toml::Table> {
        match t.get(key) {
            None => Vec::new(),
            Some(toml::Value::Array(a)) => a
                .iter()
                .enumerate()
                .filter_map(|(i, v)| match v {
                    toml::Value::Table(tt) => Some(tt),
                    other => {
                        self.bad(
                            format!("{key}[{i}]"),
                            format!("expected a table, found {}", type_name(other)),
                        );
                        None
                    }
                })
                .collect(),
            Some(v) => {
                self.bad(
                    key.to_owned(),
                    format!("expected [[{key}]] tables, found {}", type_name(v)),
                );
                Vec::new()
            }
        }
    }

    fn unknown(&mut self, t: &toml::Table, prefix: &str, known: &[&str]) {
        // toml::Table is a BTreeMap here (no preserve_order feature), so the order is stable.
        for k in t.keys() {
            if !known.contains(&k.as_str()) {
                self.bad(
                    join(prefix, k),
                    format!("unknown key (known keys: {})", known.join(", ")),
                );
            }
        }
    }
}
