//! A run's config: the typed sections of each crate, composed from a base file, `--set`
//! overrides and command-line flags.
//!
//! The base is `configs/<env>.toml` (compiled into the binary, so it works from any
//! directory) or the user's `--config FILE`. Every error names the key or flag at fault, on
//! one line.

use std::path::Path;

use actor::EnvConfig;
pub use learner::config::{ActorsConfig, CheckpointConfig, RunSection};
use learner::exploration::{Exploration, ExplorationConfig};
use learner::{Algo, AlgorithmConfig, SamplingConfig};
use protocol::NetworkConfig;
use serde::{Deserialize, Serialize};

/// Everything a run needs, section by section.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct RunConfig {
    #[serde(default)]
    pub run: RunSection,
    pub env: EnvConfig,
    #[serde(default)]
    pub network: NetworkConfig,
    #[serde(default)]
    pub sampling: SamplingConfig,
    #[serde(default)]
    pub algorithm: AlgorithmConfig,
    #[serde(default)]
    pub checkpoint: CheckpointConfig,
    #[serde(default)]
    pub actors: ActorsConfig,
    /// Absent (and not written) when the run has no exploration model.
    #[serde(default, skip_serializing_if = "ExplorationConfig::is_none")]
    pub exploration: ExplorationConfig,
}

/// The thesis instances' configs, by env id (`configs/*.toml`).
pub const BUILTIN_CONFIGS: [(&str, &str); 13] = [
    (
        "fvrs-5-5-full",
        include_str!("../../configs/fvrs-5-5-full.toml"),
    ),
    (
        "fvrs-5-5-noise",
        include_str!("../../configs/fvrs-5-5-noise.toml"),
    ),
    (
        "fvrs-5-7-full",
        include_str!("../../configs/fvrs-5-7-full.toml"),
    ),
    (
        "fvrs-5-7-noise",
        include_str!("../../configs/fvrs-5-7-noise.toml"),
    ),
    (
        "fvrs-7-8-full",
        include_str!("../../configs/fvrs-7-8-full.toml"),
    ),
    (
        "fvrs-7-8-noise",
        include_str!("../../configs/fvrs-7-8-noise.toml"),
    ),
    ("pocman", include_str!("../../configs/pocman.toml")),
    ("pocman-cnn", include_str!("../../configs/pocman-cnn.toml")),
    (
        "rocksample-11-11",
        include_str!("../../configs/rocksample-11-11.toml"),
    ),
    (
        "rocksample-4-4",
        include_str!("../../configs/rocksample-4-4.toml"),
    ),
    (
        "rocksample-5-5",
        include_str!("../../configs/rocksample-5-5.toml"),
    ),
    (
        "rocksample-5-7",
        include_str!("../../configs/rocksample-5-7.toml"),
    ),
    (
        "rocksample-7-8",
        include_str!("../../configs/rocksample-7-8.toml"),
    ),
];

/// The FVRS configs as they were under the penalty of -100 (`configs/p100/`), the base of
/// the experiments made before the configs moved to the thesis' -10: an experiment that says
/// `base = "p100"` composes its runs from these, so its committed results stay reproducible.
pub const P100_CONFIGS: [(&str, &str); 6] = [
    (
        "fvrs-5-5-full",
        include_str!("../../configs/p100/fvrs-5-5-full.toml"),
    ),
    (
        "fvrs-5-5-noise",
        include_str!("../../configs/p100/fvrs-5-5-noise.toml"),
    ),
    (
        "fvrs-5-7-full",
        include_str!("../../configs/p100/fvrs-5-7-full.toml"),
    ),
    (
        "fvrs-5-7-noise",
        include_str!("../../configs/p100/fvrs-5-7-noise.toml"),
    ),
    (
        "fvrs-7-8-full",
        include_str!("../../configs/p100/fvrs-7-8-full.toml"),
    ),
    (
        "fvrs-7-8-noise",
        include_str!("../../configs/p100/fvrs-7-8-noise.toml"),
    ),
];

/// The config of env `env` in the set `base` (`p100`): its origin and text; `None` for an
/// env the set does not hold (which then takes its built-in config).
pub fn base_config(base: &str, env: &str) -> Option<(String, &'static str)> {
    match base {
        "p100" => P100_CONFIGS
            .iter()
            .find(|(id, _)| *id == env)
            .map(|(id, text)| (format!("configs/p100/{id}.toml"), *text)),
        _ => None,
    }
}

/// The built-in config named `name` (an env id, or e.g. `pocman-cnn`).
pub fn builtin_config(name: &str) -> Option<&'static str> {
    BUILTIN_CONFIGS
        .iter()
        .find(|(id, _)| *id == name)
        .map(|(_, text)| *text)
}

/// A config problem, reported on one line with exit code 2.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
#[error("{0}")]
pub struct ConfigError(pub String);

/// What the command line says about the config.
#[derive(Clone, Debug, Default)]
pub struct Overrides {
    /// `--env ID`: picks the built-in base, or sets `env.id` over a `--config` file.
    pub env: Option<String>,
    /// `--config FILE`.
    pub config_text: Option<(String, String)>,
    /// `--set key=value`, dotted keys (`algorithm.kl_bound=0.02`).
    pub sets: Vec<String>,
    pub algo: Option<Algo>,
    pub iterations: Option<u64>,
    pub seed: Option<u64>,
    /// A user's actor binary serves the env: `custom:` ids are then allowed, unchecked.
    pub custom_actor: bool,
}

impl Overrides {
    /// Reads `--config FILE` into the overrides.
    pub fn with_config_file(mut self, path: &Path) -> Result<Self, ConfigError> {
        let text = std::fs::read_to_string(path)
            .map_err(|e| ConfigError(format!("--config {}: {e}", path.display())))?;
        self.config_text = Some((path.display().to_string(), text));
        Ok(self)
    }
}

/// The `section.key` a parse or type error at `offset` of `text` is about.
fn key_at(text: &str, offset: usize) -> String {
    let upto = &text[..offset.min(text.len())];
    let line_start = upto.rfind('\n').map_or(0, |i| i + 1);
    let line_end = text[line_start..]
        .find('\n')
        .map_or(text.len(), |i| line_start + i);
    let line = &text[line_start..line_end];
    let key = line.split('=').next().unwrap_or("").trim();
    let section = upto[..line_start]
        .lines()
        .rev()
        .find_map(|l| l.trim().strip_prefix('[').and_then(|l| l.strip_suffix(']')))
        .map(|s| s.trim().to_string());
    match section {
        Some(s) if !key.is_empty() && !key.starts_with('[') => format!("{s}.{key}"),
        Some(s) => s,
        None => key.to_string(),
    }
}

/// Parses `text` (named `origin` in errors) into `T`, naming the key of any error.
fn parse<T: serde::de::DeserializeOwned>(origin: &str, text: &str) -> Result<T, ConfigError> {
    toml::from_str(text).map_err(|e| {
        let message = e.message().trim().replace('\n', " ");
        match e.span() {
            Some(span) => ConfigError(format!(
                "{origin}: config key `{}`: {message}",
                key_at(text, span.start)
            )),
            None => ConfigError(format!("{origin}: {message}")),
        }
    })
}

/// Reads `value` as TOML (number, boolean, array), or else as a string.
fn override_value(value: &str) -> toml::Value {
    toml::from_str::<toml::Table>(&format!("v = {value}"))
        .ok()
        .and_then(|mut t| t.remove("v"))
        .unwrap_or_else(|| toml::Value::String(value.to_string()))
}

/// Sets the dotted `key` in `table`.
fn set_path(table: &mut toml::Table, key: &str, value: toml::Value) -> Result<(), ConfigError> {
    let parts: Vec<&str> = key.split('.').map(str::trim).collect();
    if parts.iter().any(|p| p.is_empty()) {
        return Err(ConfigError(format!(
            "--set `{key}`: expected SECTION.KEY=VALUE"
        )));
    }
    let mut node = table;
    for part in &parts[..parts.len() - 1] {
        let entry = node
            .entry(part.to_string())
            .or_insert_with(|| toml::Value::Table(toml::Table::new()));
        node = entry
            .as_table_mut()
            .ok_or_else(|| ConfigError(format!("--set `{key}`: `{part}` is not a section")))?;
    }
    node.insert(parts[parts.len() - 1].to_string(), value);
    Ok(())
}

/// `config` with `--set`-style overrides applied (for tools that reuse a run's config).
pub fn apply_sets(config: &RunConfig, sets: &[String]) -> Result<RunConfig, ConfigError> {
    let mut table: toml::Table =
        toml::from_str(&toml::to_string(config).expect("a config serialises"))
            .expect("a serialised config parses");
    for set in sets {
        let (key, value) = set
            .split_once('=')
            .ok_or_else(|| ConfigError(format!("--set `{set}`: expected SECTION.KEY=VALUE")))?;
        set_path(&mut table, key.trim(), override_value(value.trim()))?;
    }
    let text = toml::to_string(&table).expect("a table serialises");
    toml::from_str::<RunConfig>(&text)
        .map_err(|e| ConfigError(format!("--set: {}", e.message().trim().replace('\n', " "))))
}

/// Composes the run's config: base, then `--set`, then flags; and checks every section.
pub fn compose(o: &Overrides) -> Result<RunConfig, ConfigError> {
    let (origin, text) = match (&o.config_text, &o.env) {
        (Some((path, text)), _) => (path.clone(), text.clone()),
        (None, Some(env)) => {
            let text = builtin_config(env).ok_or_else(|| {
                let ids: Vec<&str> = BUILTIN_CONFIGS.iter().map(|(id, _)| *id).collect();
                ConfigError(format!(
                    "--env `{env}`: no built-in config; valid: {} (or give --config FILE)",
                    ids.join(", ")
                ))
            })?;
            (format!("configs/{env}.toml"), text.to_string())
        }
        (None, None) => return Err(ConfigError("give --env ID or --config FILE".into())),
    };
    let mut table: toml::Table = parse(&origin, &text)?;
    if let (Some(env), Some(_)) = (&o.env, &o.config_text) {
        set_path(&mut table, "env.id", toml::Value::String(env.clone()))?;
    }
    // Checked before the overrides, so that a bad file is named as such.
    let _: RunConfig = parse(
        &origin,
        &toml::to_string(&table).expect("a table serialises"),
    )?;
    for set in &o.sets {
        let (key, value) = set
            .split_once('=')
            .ok_or_else(|| ConfigError(format!("--set `{set}`: expected SECTION.KEY=VALUE")))?;
        set_path(&mut table, key.trim(), override_value(value.trim()))?;
        let text = toml::to_string(&table).expect("a table serialises");
        toml::from_str::<RunConfig>(&text).map_err(|e| {
            ConfigError(format!(
                "--set `{set}`: {}",
                e.message().trim().replace('\n', " ")
            ))
        })?;
    }
    let mut config: RunConfig = parse(
        "config",
        &toml::to_string(&table).expect("a table serialises"),
    )?;
    if let Some(algo) = o.algo {
        config.algorithm.algo = algo;
    }
    if let Some(iterations) = o.iterations {
        config.run.iterations = iterations;
    }
    if let Some(seed) = o.seed {
        config.run.seed = seed;
    }
    config
        .algorithm
        .validate()
        .map_err(|e| ConfigError(e.to_string()))?;
    config
        .sampling
        .validate()
        .map_err(|e| ConfigError(e.to_string()))?;
    config
        .checkpoint
        .validate()
        .map_err(|e| ConfigError(e.to_string()))?;
    config
        .actors
        .validate()
        .map_err(|e| ConfigError(e.to_string()))?;
    config.exploration.validate().map_err(ConfigError)?;
    if config.env.id.starts_with("custom:") {
        // The launcher cannot build this env; the learner adopts the spec its actors announce.
        if !o.custom_actor {
            return Err(ConfigError(format!(
                "env `{}` is served by your own actor: give --actor-cmd PATH",
                config.env.id
            )));
        }
        return Ok(config);
    }
    let env = actor::make_env(&config.env).map_err(|e| ConfigError(e.to_string()))?;
    check_against(&config, actor::Env::spec(&env))?;
    Ok(config)
}

/// [`compose`] for an env the caller holds, a user's own included (`custom:` ids need no
/// `--actor-cmd` here): the network and the exploration model are checked against its
/// `spec`, whose id the config's `[env] id` must be.
pub fn compose_for(o: &Overrides, spec: &protocol::EnvSpec) -> Result<RunConfig, ConfigError> {
    let config = compose(&Overrides {
        custom_actor: true,
        ..o.clone()
    })?;
    if config.env.id != spec.id {
        return Err(ConfigError(format!(
            "[env] id = \"{}\": the env given is `{}`",
            config.env.id, spec.id
        )));
    }
    check_against(&config, spec)?;
    Ok(config)
}

/// The network fits `spec` and the exploration model can read it.
fn check_against(config: &RunConfig, spec: &protocol::EnvSpec) -> Result<(), ConfigError> {
    protocol::Network::new(&config.network, spec.input_dim, spec.n_actions)
        .map_err(|e| ConfigError(e.to_string()))?;
    Exploration::for_run(&config.exploration, spec, config.algorithm.algo).map_err(ConfigError)?;
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    proptest::proptest! {
        #![proptest_config(proptest::prelude::ProptestConfig { cases: 1000, ..Default::default() })]

        /// A shipped config with its text damaged (cut, something inserted, a line's value
        /// replaced): composed, or refused on one line naming a key, never a panic.
        #[test]
        fn a_damaged_config_file_is_composed_or_refused_on_one_line(
            file in proptest::sample::select(vec!["fvrs-5-7-noise", "pocman-cnn", "rocksample-5-7"]),
            cut in proptest::prelude::any::<proptest::sample::Index>(),
            insert in "[a-z_\\[\\]=\" 0-9.,\n\u{e9}\u{1F600}-]{0,10}",
            replace_line in proptest::prelude::any::<bool>(),
        ) {
            let path = std::path::Path::new(env!("CARGO_MANIFEST_DIR"))
                .join("../configs")
                .join(format!("{file}.toml"));
            let text = std::fs::read_to_string(path).unwrap();
            let mut at = cut.index(text.len() + 1);
            while !text.is_char_boundary(at) {
                at -= 1;
            }
            let rest = &text[at..];
            let rest = if replace_line { rest.find('\n').map_or("", |i| &rest[i..]) } else { rest };
            let damaged = format!("{}{insert}{rest}", &text[..at]);
            let o = Overrides {
                config_text: Some(("damaged.toml".into(), damaged)),
                custom_actor: true,
                ..Overrides::default()
            };
            if let Err(e) = compose(&o) {
                proptest::prop_assert!(!e.0.contains('\n'), "{}", e.0);
            }
        }
    }

    fn env(id: &str) -> Overrides {
        Overrides {
            env: Some(id.into()),
            ..Overrides::default()
        }
    }

    #[test]
    fn every_builtin_config_composes_and_matches_its_env() {
        for (id, _) in BUILTIN_CONFIGS {
            let config = compose(&env(id)).unwrap_or_else(|e| panic!("{id}: {e}"));
            assert!(id.starts_with(&config.env.id), "{id}");
        }
        let fvrs = compose(&env("fvrs-5-7-noise")).unwrap();
        assert_eq!(fvrs.run.iterations, 600);
        assert_eq!(fvrs.sampling.steps_per_iteration, 5000);
        let cnn = compose(&env("pocman-cnn")).unwrap();
        assert!(matches!(cnn.network, NetworkConfig::Cnn(_)));
        assert_eq!(
            compose(&env("pocman"))
                .unwrap()
                .sampling
                .steps_per_iteration,
            10000
        );
    }

    #[test]
    fn overrides_and_flags_apply_in_order() {
        let o = Overrides {
            sets: vec!["algorithm.kl_bound=0.02".into(), "sampling.slots=4".into()],
            algo: Some(Algo::Trpo),
            iterations: Some(7),
            seed: Some(3),
            ..env("fvrs-5-5-full")
        };
        let c = compose(&o).unwrap();
        assert_eq!(c.algorithm.kl_bound, 0.02);
        assert_eq!(c.sampling.slots, 4);
        assert_eq!(
            (c.algorithm.algo, c.run.iterations, c.run.seed),
            (Algo::Trpo, 7, 3)
        );
        let inf = compose(&Overrides {
            sets: vec!["algorithm.entropy_loss_bound=inf".into()],
            ..env("fvrs-5-5-full")
        })
        .unwrap();
        assert_eq!(inf.algorithm.entropy_loss_bound, f64::INFINITY);
    }

    #[test]
    fn errors_name_the_key_on_one_line() {
        let cases = [
            (vec!["algorithm.kl_bnd=0.1"], "kl_bnd"),
            (vec!["algorithm.kl_bound=abc"], "algorithm.kl_bound"),
            (vec!["algorithm.kl_bound=-1"], "algorithm.kl_bound"),
            (vec!["sampling.slots=0"], "sampling.slots"),
            (vec!["env.smell=manhattan"], "smell"),
            (vec!["network.kind=rnn"], "network.kind"),
            (vec!["kl_bound"], "SECTION.KEY=VALUE"),
            (
                vec!["algorithm.entropy_loss_bound_end=0.001"],
                "algorithm.entropy_loss_decay_iterations",
            ),
            (
                vec!["algorithm.entropy_loss_decay_iterations=100"],
                "algorithm.entropy_loss_bound_end",
            ),
            (
                vec![
                    "algorithm.entropy_loss_bound_end=0",
                    "algorithm.entropy_loss_decay_iterations=100",
                ],
                "algorithm.entropy_loss_bound_end",
            ),
            (
                vec![
                    "algorithm.entropy_loss_bound_end=0.001",
                    "algorithm.entropy_loss_decay_iterations=0",
                ],
                "algorithm.entropy_loss_decay_iterations",
            ),
            (
                vec!["algorithm.baseline=\"value\"", "algorithm.gae_lambda=1.5"],
                "algorithm.gae_lambda",
            ),
            (vec!["algorithm.gae_lambda=0.95"], "baseline = \"none\""),
            (
                vec![
                    "algorithm.baseline=\"linear\"",
                    "algorithm.gae_lambda=0.95",
                    "algorithm.discount_from=\"start\"",
                ],
                "discount_from",
            ),
            (vec!["algorithm.baseline=\"critic\""], "algorithm.baseline"),
        ];
        for (sets, needle) in cases {
            let o = Overrides {
                sets: sets.iter().map(|s| s.to_string()).collect(),
                ..env("fvrs-5-5-full")
            };
            let err = compose(&o).unwrap_err().to_string();
            assert!(err.contains(needle), "{err:?} should name {needle}");
            assert!(!err.contains('\n'), "{err:?}");
        }
        let err = compose(&env("pacman")).unwrap_err().to_string();
        assert!(
            err.contains("pacman") && err.contains("fvrs-5-5-full"),
            "{err}"
        );
    }

    #[test]
    fn a_config_file_with_a_bad_key_is_refused_naming_section_and_key() {
        let o = Overrides {
            config_text: Some((
                "my.toml".into(),
                "[env]\nid = \"pocman\"\n[algorithm]\nkl_bound = \"big\"\n".into(),
            )),
            ..Overrides::default()
        };
        let err = compose(&o).unwrap_err().to_string();
        assert!(
            err.contains("my.toml") && err.contains("algorithm.kl_bound"),
            "{err}"
        );
        let o = Overrides {
            config_text: Some((
                "my.toml".into(),
                "[env]\nid = \"pocman\"\n[algorthm]\n".into(),
            )),
            ..Overrides::default()
        };
        let err = compose(&o).unwrap_err().to_string();
        assert!(err.contains("algorthm"), "{err}");
    }
}
