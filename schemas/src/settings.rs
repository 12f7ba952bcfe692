//! Range checks of configuration settings: every crate's settings struct checks its own
//! keys with these, so that a value outside its range is refused at load time, naming the
//! key, instead of running and silently rejecting every frame.

/// A setting outside its range.
#[derive(Clone, Debug, PartialEq, thiserror::Error)]
#[error("{key} = {got}: {rule}")]
pub struct InvalidSetting {
    /// The key's path in the file (`calibration.sync.max_attitude_gap_s`).
    pub key: String,
    /// The rule it breaks, in words (`must be greater than 0`).
    pub rule: String,
    /// The value given.
    pub got: String,
}

/// Builds the keys of one table and checks its values.
#[derive(Clone, Copy, Debug)]
pub struct Table<'a> {
    prefix: &'a str,
}

impl<'a> Table<'a> {
    /// The table whose keys start with `prefix` (`"calibration.sync"`; `""` for the top).
    pub fn new(prefix: &'a str) -> Self {
        Self { prefix }
    }

    /// The full path of `key` in this table.
    pub fn key(&self, key: &str) -> String {
        if self.prefix.is_empty() {
            key.to_string()
        } else {
            format!("{}.{key}", self.prefix)
        }
    }

    fn fail(&self, key: &str, got: impl std::fmt::Display, rule: String) -> InvalidSetting {
        InvalidSetting {
            key: self.key(key),
            rule,
            got: got.to_string(),
        }
    }

    /// A finite number greater than 0.
    pub fn positive(&self, key: &str, value: f64) -> Result<(), InvalidSetting> {
        if value.is_finite() && value > 0.0 {
            Ok(())
        } else {
            Err(self.fail(key, value, "must be a finite number greater than 0".into()))
        }
    }

    /// A finite number of at least 0.
    pub fn non_negative(&self, key: &str, value: f64) -> Result<(), InvalidSetting> {
        if value.is_finite() && value >= 0.0 {
            Ok(())
        } else {
            Err(self.fail(key, value, "must be a finite number of at least 0".into()))
        }
    }

    /// A finite number in `[low, high]`.
    pub fn within(&self, key: &str, value: f64, low: f64, high: f64) -> Result<(), InvalidSetting> {
        if value.is_finite() && (low..=high).contains(&value) {
            Ok(())
        } else {
            Err(self.fail(key, value, format!("must be between {low} and {high}")))
        }
    }

    /// A count of at least `low`.
    pub fn at_least(&self, key: &str, value: u64, low: u64) -> Result<(), InvalidSetting> {
        if value >= low {
            Ok(())
        } else {
            Err(self.fail(key, value, format!("must be at least {low}")))
        }
    }

    /// A rule between two keys: `ok`, else `rule` (e.g. "must be at least warmup_observations").
    pub fn require(
        &self,
        key: &str,
        value: impl std::fmt::Display,
        ok: bool,
        rule: &str,
    ) -> Result<(), InvalidSetting> {
        if ok {
            Ok(())
        } else {
            Err(self.fail(key, value, rule.to_string()))
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn each_rule_refuses_its_edges_and_names_the_key() {
        let t = Table::new("calibration.sync");
        assert!(t.positive("a", 0.1).is_ok());
        for bad in [0.0, -1.0, f64::NAN, f64::INFINITY] {
            let e = t.positive("a", bad).unwrap_err();
            assert_eq!(e.key, "calibration.sync.a");
        }
        assert!(t.non_negative("a", 0.0).is_ok());
        assert!(t.non_negative("a", -1e-9).is_err());
        assert!(t.within("a", 1.0, 1.0, 2.0).is_ok());
        assert!(t.within("a", 2.5, 1.0, 2.0).is_err());
        assert!(t.at_least("n", 3, 3).is_ok());
        let e = t.at_least("n", 2, 3).unwrap_err();
        assert_eq!(e.to_string(), "calibration.sync.n = 2: must be at least 3");
        assert_eq!(Table::new("").key("x"), "x");
    }
}
