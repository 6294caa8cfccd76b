//! Experiment presets embedded in the binary (`--preset NAME`); the files live in
//! `deploy/experiments/ENV-ALGO.toml`.

/// (name, TOML text) of every preset.
pub const PRESETS: &[(&str, &str)] = &[
    (
        "striker2d-mape-iso",
        include_str!("../../deploy/experiments/striker2d-mape-iso.toml"),
    ),
    (
        "striker2d-mape-isolinedd",
        include_str!("../../deploy/experiments/striker2d-mape-isolinedd.toml"),
    ),
    (
        "striker2d-dde",
        include_str!("../../deploy/experiments/striker2d-dde.toml"),
    ),
    (
        "striker2d-poms",
        include_str!("../../deploy/experiments/striker2d-poms.toml"),
    ),
    (
        "striker2d-poms-no-jacobian",
        include_str!("../../deploy/experiments/striker2d-poms-no-jacobian.toml"),
    ),
    (
        "striker2d-poms-pca",
        include_str!("../../deploy/experiments/striker2d-poms-pca.toml"),
    ),
    (
        "striker2d-ps-uniform",
        include_str!("../../deploy/experiments/striker2d-ps-uniform.toml"),
    ),
    (
        "striker2d-ps-glorot",
        include_str!("../../deploy/experiments/striker2d-ps-glorot.toml"),
    ),
    (
        "bipedal-walker-mape-iso",
        include_str!("../../deploy/experiments/bipedal-walker-mape-iso.toml"),
    ),
    (
        "bipedal-walker-mape-isolinedd",
        include_str!("../../deploy/experiments/bipedal-walker-mape-isolinedd.toml"),
    ),
    (
        "bipedal-walker-dde",
        include_str!("../../deploy/experiments/bipedal-walker-dde.toml"),
    ),
    (
        "bipedal-walker-poms",
        include_str!("../../deploy/experiments/bipedal-walker-poms.toml"),
    ),
    (
        "bipedal-walker-poms-no-jacobian",
        include_str!("../../deploy/experiments/bipedal-walker-poms-no-jacobian.toml"),
    ),
    (
        "bipedal-walker-poms-pca",
        include_str!("../../deploy/experiments/bipedal-walker-poms-pca.toml"),
    ),
    (
        "bipedal-walker-ps-uniform",
        include_str!("../../deploy/experiments/bipedal-walker-ps-uniform.toml"),
    ),
    (
        "bipedal-walker-ps-glorot",
        include_str!("../../deploy/experiments/bipedal-walker-ps-glorot.toml"),
    ),
    (
        "bipedal-kicker-mape-iso",
        include_str!("../../deploy/experiments/bipedal-kicker-mape-iso.toml"),
    ),
    (
        "bipedal-kicker-mape-isolinedd",
        include_str!("../../deploy/experiments/bipedal-kicker-mape-isolinedd.toml"),
    ),
    (
        "bipedal-kicker-dde",
        include_str!("../../deploy/experiments/bipedal-kicker-dde.toml"),
    ),
    (
        "bipedal-kicker-poms",
        include_str!("../../deploy/experiments/bipedal-kicker-poms.toml"),
    ),
    (
        "bipedal-kicker-poms-no-jacobian",
        include_str!("../../deploy/experiments/bipedal-kicker-poms-no-jacobian.toml"),
    ),
    (
        "bipedal-kicker-poms-pca",
        include_str!("../../deploy/experiments/bipedal-kicker-poms-pca.toml"),
    ),
    (
        "bipedal-kicker-ps-uniform",
        include_str!("../../deploy/experiments/bipedal-kicker-ps-uniform.toml"),
    ),
    (
        "bipedal-kicker-ps-glorot",
        include_str!("../../deploy/experiments/bipedal-kicker-ps-glorot.toml"),
    ),
    (
        "panda-striker-mape-iso",
        include_str!("../../deploy/experiments/panda-striker-mape-iso.toml"),
    ),
    (
        "panda-striker-mape-isolinedd",
        include_str!("../../deploy/experiments/panda-striker-mape-isolinedd.toml"),
    ),
    (
        "panda-striker-dde",
        include_str!("../../deploy/experiments/panda-striker-dde.toml"),
    ),
    (
        "panda-striker-poms",
        include_str!("../../deploy/experiments/panda-striker-poms.toml"),
    ),
    (
        "panda-striker-poms-no-jacobian",
        include_str!("../../deploy/experiments/panda-striker-poms-no-jacobian.toml"),
    ),
    (
        "panda-striker-poms-pca",
        include_str!("../../deploy/experiments/panda-striker-poms-pca.toml"),
    ),
    (
        "panda-striker-ps-uniform",
        include_str!("../../deploy/experiments/panda-striker-ps-uniform.toml"),
    ),
    (
        "panda-striker-ps-glorot",
        include_str!("../../deploy/experiments/panda-striker-ps-glorot.toml"),
    ),
];

use crate::config::ExperimentSpec;

/// Why a preset or config file could not be used.
#[derive(Debug, thiserror::Error)]
pub enum PresetError {
    /// No embedded preset has that name.
    #[error("unknown preset `{given}`; known presets: {known}")]
    Unknown {
        /// What was asked for.
        given: String,
        /// The embedded names, comma separated.
        known: String,
    },
    /// The TOML does not describe an experiment spec.
    #[error("{source_name} is not a valid experiment spec: {message}")]
    Parse {
        /// Preset name or file path.
        source_name: String,
        /// The parser's message.
        message: String,
    },
}

/// The TOML text of preset `name`.
pub fn text(name: &str) -> Option<&'static str> {
    PRESETS.iter().find(|(n, _)| *n == name).map(|(_, t)| *t)
}

/// Parses an experiment spec from TOML (`source_name` names it in errors); fields left
/// out take their defaults ([`ExperimentSpec::from_toml`]).
pub fn parse(source_name: &str, text: &str) -> Result<ExperimentSpec, PresetError> {
    ExperimentSpec::from_toml(text).map_err(|message| PresetError::Parse {
        source_name: source_name.to_owned(),
        message,
    })
}

/// The spec of preset `name`.
pub fn load(name: &str) -> Result<ExperimentSpec, PresetError> {
    let text = text(name).ok_or_else(|| PresetError::Unknown {
        given: name.to_owned(),
        known: PRESETS
            .iter()
            .map(|(n, _)| *n)
            .collect::<Vec<_>>()
            .join(", "),
    })?;
    parse(name, text)
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::config::Algo;
    use poms_envs::EnvKind;

    #[test]
    fn every_preset_of_a_known_env_loads_and_validates() {
        let mut checked = 0;
        let mut skipped = Vec::new();
        for (name, text) in PRESETS {
            let value: toml::Table = toml::from_str(text).expect("preset is TOML");
            let env = value
                .get("env")
                .and_then(|v| v.as_str())
                .unwrap_or_default();
            // Presets for environments not built on this branch are skipped (only those).
            if env.parse::<EnvKind>().is_err() {
                skipped.push(*name);
                continue;
            }
            let spec = load(name).unwrap_or_else(|e| panic!("{e}"));
            spec.validate().unwrap_or_else(|e| panic!("{name}: {e}"));
            assert_eq!(*name, format!("{}-{}", spec.env, spec.algo));
            assert!(text.contains("VARIANCE") && text.contains("STANDARD DEVIATION"));
            checked += 1;
        }
        assert_eq!(PRESETS.len(), 32);
        assert!(
            checked >= Algo::ALL.len(),
            "checked {checked}, skipped {skipped:?}"
        );
        assert!(load("striker2d-nothing").is_err());
        let poms = load("striker2d-poms").expect("loads");
        let s = poms.manifold_settings();
        assert_eq!(
            (s.hidden_size, s.latent_size, s.sigma_theta),
            (100, 50, 0.1)
        );
        assert_eq!(s.train.learning_rate, 1e-5);
        assert_eq!(s.train.max_epochs, 20_000);
        assert_eq!(poms.manifold.schedule, crate::config::TrainSchedule::Paper);
    }
}
