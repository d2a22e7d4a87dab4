//! Saving and loading a model: `<dir>/model.bpk` (burnpack record of every parameter) and
//! `<dir>/model.json` (the [`ModelConfig`](super::ModelConfig)).

use std::path::Path;

use burn::prelude::*;
use burn::store::ModuleRecord;
use burn::tensor::Bytes;

use super::{FinderNet, ModelConfig};

/// Why a model could not be saved or loaded.
#[derive(Debug, thiserror::Error)]
pub enum WeightsError {
    /// A file could not be read or written.
    #[error("{path}: {source}")]
    Io {
        /// File.
        path: String,
        /// Cause.
        source: std::io::Error,
    },
    /// The configuration is not valid JSON for a model.
    #[error("{path}: bad model configuration: {source}")]
    Config {
        /// File.
        path: String,
        /// Cause.
        source: serde_json::Error,
    },
    /// The weights do not fit the configuration or are damaged.
    #[error("{path}: cannot load weights: {message}")]
    Record {
        /// File.
        path: String,
        /// Cause.
        message: String,
    },
    /// A retrained ablation given where the whole method runs.
    #[error(
        "{path}: the model was trained as the ablation {ablation:?} (its model.json's `ablation`); the agent, the \
         broker, encode, register and eval-bev run the whole method, so it is only scored beside the whole model \
         (`findernet eval --ablation-model`)"
    )]
    Ablation {
        /// Model folder.
        path: String,
        /// What it was trained without.
        ablation: super::Ablation,
    },
}

/// The shipped model's configuration (`common/weights/model.json`).
pub const EMBEDDED_CONFIG: &[u8] = include_bytes!("../../weights/model.json");
/// The shipped model's weights (`common/weights/model.bpk`); see `docs/MODEL.md`.
pub const EMBEDDED_WEIGHTS: &[u8] = include_bytes!("../../weights/model.bpk");

/// The shipped model, embedded in the binary, so every command works without training.
pub fn embedded(device: &Device) -> Result<FinderNet, WeightsError> {
    from_bytes(EMBEDDED_CONFIG, EMBEDDED_WEIGHTS, "embedded model", device)
}

/// The shipped BEV model's configuration (`common/weights/bev/model.json`).
pub const EMBEDDED_BEV_CONFIG: &[u8] = include_bytes!("../../weights/bev/model.json");
/// The shipped BEV model's weights (`common/weights/bev/model.bpk`): trained on real KITTI 00
/// BEV density images, frames 0-2999 only; see `docs/MODEL.md`.
pub const EMBEDDED_BEV_WEIGHTS: &[u8] = include_bytes!("../../weights/bev/model.bpk");

/// The shipped model for BEV density images (with its learned retrieval key).
pub fn embedded_bev(device: &Device) -> Result<FinderNet, WeightsError> {
    from_bytes(EMBEDDED_BEV_CONFIG, EMBEDDED_BEV_WEIGHTS, "embedded BEV model", device)
}

/// The model in `dir`, or the embedded one when `dir` is None.
pub fn load_or_embedded(dir: Option<&Path>, device: &Device) -> Result<FinderNet, WeightsError> {
    match dir {
        Some(d) => load(d, device),
        None => embedded(device),
    }
}

/// [`load_or_embedded`] for the commands that run the whole method (the agent, the broker,
/// `encode`, `register`, `eval-bev`): a retrained ablation is refused by name, since they
/// would canonicalise and turn by the DYT what it was trained without.
pub fn load_whole_or_embedded(dir: Option<&Path>, device: &Device) -> Result<FinderNet, WeightsError> {
    let model = load_or_embedded(dir, device)?;
    match model.config.ablation {
        Some(ablation) => Err(WeightsError::Ablation {
            path: dir.map_or_else(|| "embedded model".into(), |d| d.display().to_string()),
            ablation,
        }),
        None => Ok(model),
    }
}

/// Save `model` into `dir` (created if needed).
pub fn save(model: &FinderNet, dir: &Path) -> Result<(), WeightsError> {
    save_module(model, &model.config, dir, "model")
}

/// Save any module as `<dir>/<stem>.json` (its configuration) and `<dir>/<stem>.bpk`.
pub fn save_module<M: Module>(
    module: &M,
    config: &impl serde::Serialize,
    dir: &Path,
    stem: &str,
) -> Result<(), WeightsError> {
    let io = |p: &Path| {
        let path = p.display().to_string();
        move |source| WeightsError::Io { path, source }
    };
    std::fs::create_dir_all(dir).map_err(io(dir))?;
    let cfg_path = dir.join(format!("{stem}.json"));
    let json = serde_json::to_string_pretty(config).expect("config serialises");
    std::fs::write(&cfg_path, json + "\n").map_err(io(&cfg_path))?;
    let bpk = dir.join(format!("{stem}.bpk"));
    module
        .clone()
        .into_record()
        .save(&bpk)
        .map_err(|e| WeightsError::Record { path: bpk.display().to_string(), message: format!("{e:?}") })
}

/// The bytes of `<dir>/<stem>.json` and `<dir>/<stem>.bpk`, and the weights' path for errors.
pub fn read_module_files(dir: &Path, stem: &str) -> Result<(Vec<u8>, Vec<u8>, String), WeightsError> {
    let read = |p: std::path::PathBuf| {
        std::fs::read(&p).map_err(|source| WeightsError::Io { path: p.display().to_string(), source })
    };
    let bpk = dir.join(format!("{stem}.bpk"));
    Ok((read(dir.join(format!("{stem}.json")))?, read(bpk.clone())?, bpk.display().to_string()))
}

/// Load burnpack `weights` into a freshly built module; `name` labels errors.
pub fn load_weights<M: Module>(fresh: M, weights: &[u8], name: &str) -> Result<M, WeightsError> {
    let record = ModuleRecord::from_bytes(Bytes::from_bytes_vec(weights.to_vec()))
        .map_err(|e| WeightsError::Record { path: name.into(), message: format!("{e:?}") })?;
    fresh.try_load_record(record).map_err(|e| WeightsError::Record { path: name.into(), message: format!("{e:?}") })
}

/// Load a model saved by [`save`] onto `device`.
pub fn load(dir: &Path, device: &Device) -> Result<FinderNet, WeightsError> {
    let (json, weights, name) = read_module_files(dir, "model")?;
    from_bytes(&json, &weights, &name, device)
}

/// Load a model from the bytes of its `model.json` and `model.bpk`; `name` labels errors.
pub fn from_bytes(config_json: &[u8], weights: &[u8], name: &str, device: &Device) -> Result<FinderNet, WeightsError> {
    let config: ModelConfig =
        serde_json::from_slice(config_json).map_err(|source| WeightsError::Config { path: name.into(), source })?;
    load_weights(FinderNet::new(config, device), weights, name)
}

/// The model in `dir` (or the embedded one) for training its decoder: when the weights come
/// from an earlier decoder architecture, the encoder and distance head are loaded and the
/// decoder starts freshly initialised (with a warning). Returns the model and whether the
/// decoder was re-initialised.
pub fn load_for_decoder_training(dir: Option<&Path>, device: &Device) -> Result<(FinderNet, bool), WeightsError> {
    if let Ok(m) = load_or_embedded(dir, device) {
        return Ok((m, false));
    }
    let (json, weights, name) = match dir {
        Some(d) => read_module_files(d, "model")?,
        None => (EMBEDDED_CONFIG.to_vec(), EMBEDDED_WEIGHTS.to_vec(), "embedded model".to_owned()),
    };
    let config: ModelConfig =
        serde_json::from_slice(&json).map_err(|source| WeightsError::Config { path: name.clone(), source })?;
    let record = ModuleRecord::from_bytes(Bytes::from_bytes_vec(weights))
        .map_err(|e| WeightsError::Record { path: name.clone(), message: format!("{e:?}") })?
        .allow_partial(true)
        .allow_unused(true);
    let fresh = FinderNet::new(config, device);
    let decoder_before = fresh.decoder.clone();
    let mut model = fresh
        .try_load_record(record)
        .map_err(|e| WeightsError::Record { path: name.clone(), message: format!("{e:?}") })?;
    // Whatever the record held for a decoder of another shape was left unused.
    model.decoder = decoder_before;
    tracing::warn!(model = %name, "weights from an earlier decoder architecture: encoder and head loaded, decoder re-initialised");
    Ok((model, true))
}
