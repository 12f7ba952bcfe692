//! Writing a [`Scenario`] back as TOML, in the shipped scenarios' layout: top-level keys,
//! `[origin]`, then one `[[vehicle]]` per vehicle with its trajectory and sensors as inline
//! tables and its pod as a `[vehicle.pod]` section.
//!
//! Keys are written in a fixed order (a priority list, then alphabetical) rather than in
//! the order of `toml`'s map type, which depends on which cargo features the build
//! happens to unify: the same scenario must give the same bytes in every build.

use std::fmt::Write as _;

use toml::Value;

use crate::SimError;
use crate::scenario::Scenario;

/// Keys that come first, in this order; every other key follows alphabetically.
const FIRST_KEYS: &[&str] = &[
    "name",
    "duration_s",
    "start_unix_ns",
    "tick_s",
    "wind_ned_mps",
    "id",
    "kind",
    "trajectory",
    "type",
    "mode",
    "target",
    "schedule",
    "from_s",
    "to_s",
    "mount_deg",
    "lever_arm_m",
    "reported_lever_arm_m",
    "camera",
    "gimbal",
    "tracker",
];

fn rank(key: &str) -> (usize, &str) {
    (
        FIRST_KEYS
            .iter()
            .position(|k| *k == key)
            .unwrap_or(FIRST_KEYS.len()),
        key,
    )
}

fn sorted(table: &toml::Table) -> Vec<(&String, &Value)> {
    let mut entries: Vec<(&String, &Value)> = table.iter().collect();
    entries.sort_by(|a, b| rank(a.0).cmp(&rank(b.0)));
    entries
}

/// One value on one line: tables inline, arrays inline.
fn inline(value: &Value, out: &mut String) {
    match value {
        Value::Table(t) if t.is_empty() => out.push_str("{}"),
        Value::Table(t) => {
            out.push_str("{ ");
            for (k, (key, v)) in sorted(t).into_iter().enumerate() {
                if k > 0 {
                    out.push_str(", ");
                }
                out.push_str(key);
                out.push_str(" = ");
                inline(v, out);
            }
            out.push_str(" }");
        }
        Value::Array(a) => {
            out.push('[');
            for (k, v) in a.iter().enumerate() {
                if k > 0 {
                    out.push_str(", ");
                }
                inline(v, out);
            }
            out.push(']');
        }
        // Scalars through `toml`'s own writer: string escapes, `2.0` not `2`, `inf`.
        scalar => {
            let _ = write!(out, "{scalar}");
        }
    }
}

/// `key = value` lines of a section: plain values first, then inline tables, skipping
/// the keys that become sections of their own.
fn section(table: &toml::Table, skip: &[&str], out: &mut String) {
    let entries = sorted(table);
    let is_table = |v: &Value| matches!(v, Value::Table(_));
    for pass_tables in [false, true] {
        for (key, v) in &entries {
            if skip.contains(&key.as_str()) || is_table(v) != pass_tables {
                continue;
            }
            out.push_str(key);
            out.push_str(" = ");
            inline(v, out);
            out.push('\n');
        }
    }
}

fn toml_error(e: impl std::fmt::Display) -> SimError {
    SimError::Toml(e.to_string())
}

impl Scenario {
    /// The scenario as TOML that [`Scenario::from_toml`] reads back to the same values
    /// (every field written, defaults included). Deterministic: the same scenario gives
    /// the same bytes.
    pub fn to_toml(&self) -> Result<String, SimError> {
        let Value::Table(root) = Value::try_from(self).map_err(toml_error)? else {
            return Err(toml_error("a scenario serialises to a table"));
        };
        let mut out = String::new();
        section(&root, &["origin", "vehicle"], &mut out);
        if let Some(origin) = root.get("origin") {
            out.push_str("\n[origin]\n");
            inline_section(origin, &mut out)?;
        }
        if let Some(Value::Array(vehicles)) = root.get("vehicle") {
            for v in vehicles {
                let Value::Table(t) = v else {
                    return Err(toml_error("a vehicle serialises to a table"));
                };
                out.push_str("\n[[vehicle]]\n");
                section(t, &["pod"], &mut out);
                if let Some(pod) = t.get("pod") {
                    out.push_str("\n[vehicle.pod]\n");
                    inline_section(pod, &mut out)?;
                }
            }
        }
        Ok(out)
    }
}

fn inline_section(value: &Value, out: &mut String) -> Result<(), SimError> {
    let Value::Table(t) = value else {
        return Err(toml_error("a section serialises to a table"));
    };
    section(t, &[], out);
    Ok(())
}

#[cfg(test)]
mod tests {
    use crate::scenario::{DEMO_SCENARIO, Scenario};

    #[test]
    fn the_demo_reads_back_to_the_same_scenario() {
        let demo = Scenario::from_toml(DEMO_SCENARIO).expect("demo");
        let text = demo.to_toml().expect("writes");
        let back = Scenario::from_toml(&text).expect("reads back");
        // Debug prints every field with full f64 precision.
        assert_eq!(format!("{demo:?}"), format!("{back:?}"));
        assert!(text.contains("\n[[vehicle]]\nid = \"ugv-1\"\nkind = \"ground\"\n"));
        assert!(text.contains("\n[vehicle.pod]\nmount_deg = [2.5, -1.8, 0.6]\n"));
        assert_eq!(back.to_toml().expect("writes"), text);
    }
}
