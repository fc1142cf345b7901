//! A thruster model file: the `[thruster]` parameters of model (16) and the
//! optional tuning sections of the bank, all SI units.
//!
//! ```toml
//! [thruster]            # required
//! kv = 67.5610e-5       # ... as in the README
//! [envelope]            # optional: largest faults to identify
//! [observers]           # optional: gains
//! [detection]           # optional: false-alarm rate, smallest faults, debounce, gaps
//! [identification]      # optional: the size trackers' time scales
//! [limits]              # optional: sample plausibility
//! [commissioning]       # optional: learning the thruster's own baseline
//! ```

use std::path::Path;

use fleetdiag_fdi::{BankConfig, ThrusterParams};
use fleetdiag_fdi::{
    Commissioning, Detection, FaultEnvelope, Identification, ObserverGains, SampleLimits,
};
use serde::{Deserialize, Serialize};

/// The contents of a model file.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct ModelFile {
    /// Parameters of model (16).
    pub thruster: ThrusterParams,
    /// Fault envelope.
    #[serde(default)]
    pub envelope: FaultEnvelope,
    /// Observer gains.
    #[serde(default)]
    pub observers: ObserverGains,
    /// Detection and isolation.
    #[serde(default)]
    pub detection: Detection,
    /// Identification of the fault sizes.
    #[serde(default)]
    pub identification: Identification,
    /// Sample plausibility limits.
    #[serde(default)]
    pub limits: SampleLimits,
    /// Commissioning; absent: the service config's `[commissioning]`.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub commissioning: Option<Commissioning>,
}

impl Default for ModelFile {
    /// The paper's thruster with default tuning and no `[commissioning]` of
    /// its own.
    fn default() -> Self {
        Self {
            commissioning: None,
            ..Self::from_parts(ThrusterParams::PAPER, BankConfig::default())
        }
    }
}

/// Why a model file could not be used.
#[derive(Debug, thiserror::Error)]
pub enum ModelFileError {
    /// The file could not be read.
    #[error("cannot read model file {path}: {source}")]
    Read {
        /// The path.
        path: String,
        /// The I/O error.
        source: std::io::Error,
    },
    /// The file is not a valid model.
    #[error("invalid model file {path}: {message}")]
    Parse {
        /// The path.
        path: String,
        /// What is wrong, with its location.
        message: String,
    },
}

impl ModelFile {
    /// Assembles a model file from its parts.
    pub fn from_parts(thruster: ThrusterParams, bank: BankConfig) -> Self {
        Self {
            thruster,
            envelope: bank.envelope,
            observers: bank.observers,
            detection: bank.detection,
            identification: bank.identification,
            limits: bank.limits,
            commissioning: Some(bank.commissioning),
        }
    }

    /// This model with `commissioning` where it sets none of its own.
    #[must_use]
    pub fn with_default_commissioning(mut self, commissioning: Commissioning) -> Self {
        self.commissioning.get_or_insert(commissioning);
        self
    }

    /// The bank configuration part.
    pub fn bank_config(&self) -> BankConfig {
        BankConfig {
            envelope: self.envelope,
            observers: self.observers,
            detection: self.detection,
            identification: self.identification,
            limits: self.limits,
            commissioning: self.commissioning.unwrap_or_default(),
        }
    }

    /// Parses TOML text; `origin` names it in errors.
    pub fn parse(text: &str, origin: &str) -> Result<Self, ModelFileError> {
        toml::from_str(text).map_err(|e| ModelFileError::Parse {
            path: origin.to_string(),
            message: e.to_string(),
        })
    }

    /// Reads and parses a file.
    pub fn load(path: &Path) -> Result<Self, ModelFileError> {
        let text = std::fs::read_to_string(path).map_err(|source| ModelFileError::Read {
            path: path.display().to_string(),
            source,
        })?;
        Self::parse(&text, &path.display().to_string())
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn thruster_section_alone_gets_default_tuning() {
        let text = r#"
            [thruster]
            kv = 67.5610e-5
            j = 0.025
            rm = 0.65
            lm = 0.00026
            kw = 0.135
            ku = 27.71
            km = 0.135
            diameter = 0.178
            k = [0.015, 0.02, 0.0002, -0.02]
            rho = 1030.0
        "#;
        let m = ModelFile::parse(text, "inline").expect("parses");
        assert_eq!(m, ModelFile::default());
    }

    #[test]
    fn tuning_sections_override_and_unknown_keys_are_refused() {
        let base = toml::to_string(&ModelFile::default()).expect("serialises");
        let m = ModelFile::parse(&base, "x").expect("round trip");
        assert_eq!(m, ModelFile::default());
        let text = base.replace("debounce_s = 0.05", "debounce_s = 0.2");
        assert_eq!(
            ModelFile::parse(&text, "x")
                .expect("parses")
                .detection
                .debounce_s,
            0.2
        );
        let bad = format!("{base}\n[surprise]\nx = 1\n");
        let err = ModelFile::parse(&bad, "m.toml").expect_err("unknown section");
        assert!(err.to_string().contains("m.toml"), "{err}");
    }
}
