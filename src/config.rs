//! Configuration plumbing shared by every layer: YAML (serde-saphyr) with unknown keys refused and
//! a default for every key, the [`Validate`] trait each configuration struct implements beside its
//! definition, and [`ConfigError`], which lists every problem with its full key.
//!
//! The structs themselves live with their owners: the estimator's in [`crate::nav::config`], each
//! aiding source's in its file under [`crate::nav::aiding`], the daemon's in
//! [`crate::mavlink::config`]. Units in key names are the ones datasheets use; each owner converts
//! to SI once.

use std::path::Path;

/// One value that is out of its range, by its full key (`estimator.initial.tilt_deg`).
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct Problem {
    pub key: String,
    pub message: String,
}

impl std::fmt::Display for Problem {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        write!(f, "{} {}", self.key, self.message)
    }
}

#[derive(Debug, thiserror::Error)]
pub enum ConfigError {
    #[error("{file}: {source}")]
    Io {
        file: String,
        source: std::io::Error,
    },
    #[error("{file}: {msg}")]
    Yaml { file: String, msg: String },
    /// Values serde accepted but that are out of range; `file` when they came from one.
    #[error("{}{}", file.as_ref().map_or("invalid configuration: ".into(), |f| format!("{f}: ")), join(problems))]
    Invalid {
        file: Option<String>,
        problems: Vec<Problem>,
    },
}

fn join(problems: &[Problem]) -> String {
    let v: Vec<String> = problems.iter().map(Problem::to_string).collect();
    v.join("; ")
}

impl ConfigError {
    /// The out-of-range keys, for callers and tests that want them one by one.
    pub fn problems(&self) -> &[Problem] {
        match self {
            ConfigError::Invalid { problems, .. } => problems,
            _ => &[],
        }
    }

    /// One problem that is not tied to a key of a struct (a file's content, a cross-check).
    pub fn invalid(key: impl Into<String>, message: impl Into<String>) -> Self {
        ConfigError::Invalid {
            file: None,
            problems: vec![Problem {
                key: key.into(),
                message: message.into(),
            }],
        }
    }
}

/// The problems found so far, under the key prefix of the struct being checked.
#[derive(Debug, Default)]
pub struct Problems {
    prefix: String,
    list: Vec<Problem>,
}

impl Problems {
    /// Record a problem with `key` (relative to the struct being checked) unless `ok`.
    pub fn check(&mut self, key: &str, ok: bool, message: impl FnOnce() -> String) {
        if !ok {
            self.list.push(Problem {
                key: format!("{}{key}", self.prefix),
                message: message(),
            });
        }
    }

    /// A finite number > 0.
    pub fn positive(&mut self, key: &str, v: f64) {
        self.check(key, v.is_finite() && v > 0.0, || {
            format!("must be a positive number (got {v})")
        });
    }

    /// A finite number ≥ 0.
    pub fn non_negative(&mut self, key: &str, v: f64) {
        self.check(key, v.is_finite() && v >= 0.0, || {
            format!("must be ≥ 0 (got {v})")
        });
    }

    /// Within [lo, hi] (only checked for a positive finite value; [`Problems::positive`] reports
    /// the others).
    pub fn within(&mut self, key: &str, v: f64, lo: f64, hi: f64) {
        self.check(
            key,
            !(v.is_finite() && v > 0.0) || (lo..=hi).contains(&v),
            || format!("must be within {lo}..={hi} (got {v})"),
        );
    }

    /// Check a nested struct under `key.`.
    pub fn nested<V: Validate + ?Sized>(&mut self, key: &str, v: &V) {
        let inner = format!("{}{key}.", self.prefix);
        let outer = std::mem::replace(&mut self.prefix, inner);
        v.check(self);
        self.prefix = outer;
    }

    pub fn into_result(self) -> Result<(), ConfigError> {
        if self.list.is_empty() {
            Ok(())
        } else {
            Err(ConfigError::Invalid {
                file: None,
                problems: self.list,
            })
        }
    }
}

/// Range checks serde cannot do, beside each configuration struct's definition.
pub trait Validate {
    /// Record every out-of-range value (keys relative to this struct).
    fn check(&self, p: &mut Problems);

    /// Every problem, with its full key.
    fn validate(&self) -> Result<(), ConfigError> {
        let mut p = Problems::default();
        self.check(&mut p);
        p.into_result()
    }
}

/// Parse a YAML document into `T` (unknown keys refused; the error names key, line and column).
pub fn from_yaml_str<T: serde::de::DeserializeOwned>(
    text: &str,
    name: &str,
) -> Result<T, ConfigError> {
    serde_saphyr::from_str::<T>(text).map_err(|e| ConfigError::Yaml {
        file: name.to_string(),
        msg: e.to_string(),
    })
}

/// Read, parse and validate a configuration file; errors name the file.
pub fn load<T: serde::de::DeserializeOwned + Validate>(path: &Path) -> Result<T, ConfigError> {
    let name = path.display().to_string();
    let text = std::fs::read_to_string(path).map_err(|e| ConfigError::Io {
        file: name.clone(),
        source: e,
    })?;
    let cfg: T = from_yaml_str(&text, &name)?;
    cfg.validate().map_err(|e| match e {
        ConfigError::Invalid { problems, .. } => ConfigError::Invalid {
            file: Some(name),
            problems,
        },
        other => other,
    })?;
    Ok(cfg)
}

#[cfg(test)]
mod tests {
    use super::*;

    struct Inner {
        x: f64,
    }
    impl Validate for Inner {
        fn check(&self, p: &mut Problems) {
            p.positive("x", self.x);
        }
    }
    struct Outer {
        inner: Inner,
        rate: f64,
    }
    impl Validate for Outer {
        fn check(&self, p: &mut Problems) {
            p.nested("inner", &self.inner);
            p.within("rate", self.rate, 1.0, 10.0);
        }
    }

    #[test]
    fn problems_carry_full_keys_and_every_problem_is_listed() {
        let e = Outer {
            inner: Inner { x: f64::NAN },
            rate: 20.0,
        }
        .validate()
        .unwrap_err();
        let keys: Vec<&str> = e.problems().iter().map(|p| p.key.as_str()).collect();
        assert_eq!(keys, ["inner.x", "rate"]);
        let s = e.to_string();
        assert!(
            s.contains("inner.x must be a positive number (got NaN)"),
            "{s}"
        );
        assert!(s.contains("rate must be within 1..=10 (got 20)"), "{s}");
        Outer {
            inner: Inner { x: 1.0 },
            rate: 5.0,
        }
        .validate()
        .unwrap();
    }
}
