//! Retrained ablations in `findernet eval`: models trained without a part of the method
//! (`ModelConfig.ablation`, made by `findernet train-place --ablate`), read and checked
//! against the model, then scored beside it on the same frames and labels.

use std::path::PathBuf;

use burn::prelude::*;

use super::{Baselines, Inputs, PlaceMethod, SequenceEvalConfig, SequenceEvalError, encode_all, wire};
use crate::eval::place::{LatentScorer, Truth, evaluate_learned};
use crate::model::{Ablation, FinderNet};
use crate::progress::bar;

/// Read the retrained ablations. The model itself must be the whole method, and each
/// ablation must say what it was trained without (one of each kind) and read the model's
/// DEM grid, whose unlevelled DEMs the ablation without canonicalisation is given.
pub(super) fn load_ablations(
    model: &FinderNet,
    dirs: &[PathBuf],
    device: &Device,
) -> Result<Vec<(Ablation, FinderNet)>, SequenceEvalError> {
    if let Some(a) = model.config.ablation {
        return Err(SequenceEvalError::Model {
            path: "--model".into(),
            message: format!(
                "the model was trained as the ablation {a:?}: give it as an ablation model beside the whole model"
            ),
        });
    }
    let mut out: Vec<(Ablation, FinderNet)> = Vec::new();
    for dir in dirs {
        let fail = |message: String| SequenceEvalError::Model { path: dir.display().to_string(), message };
        let m = crate::model::weights::load(dir, device).map_err(|e| fail(e.to_string()))?;
        let a = m.config.ablation.ok_or_else(|| fail("not an ablation: its model.json has no `ablation`".into()))?;
        if m.config.dem != model.config.dem || m.config.raster != model.config.raster {
            return Err(fail("its DEM grid or raster differs from the model's".into()));
        }
        if out.iter().any(|(b, _)| *b == a) {
            return Err(fail(format!("a second ablation {a:?}")));
        }
        out.push((a, m));
    }
    Ok(out)
}

/// The retrained ablations on the same frames: the model without canonicalisation reads the
/// unlevelled DEMs `flat`, the one without the DYT scores its candidates unturned.
pub(super) fn run_retrained(
    inputs: &Inputs<'_>,
    flat: &[Vec<f32>],
    truth: &Truth<'_>,
    present: &[bool],
    config: &SequenceEvalConfig,
    baselines: &mut Baselines,
) -> Vec<PlaceMethod> {
    let device = Device::flex();
    let mut methods = Vec::new();
    for (ablation, model) in inputs.ablations {
        let (dems, name, file, legend, slot): (Vec<&[f32]>, _, _, _, _) = match ablation {
            Ablation::NoCanonicalisation => (
                flat.iter().map(Vec::as_slice).collect(),
                "findernet retrained without canonicalisation",
                "retrained_no_canon",
                "retrained, no canonicalisation",
                &mut baselines.retrained_no_canonicalisation,
            ),
            Ablation::NoDyt => (
                (0..inputs.dems.len()).map(|i| inputs.dems.dem(i)).collect(),
                "findernet retrained without DYT",
                "retrained_no_dyt",
                "retrained, no DYT",
                &mut baselines.retrained_no_dyt,
            ),
        };
        let b = bar(dems.len() as u64, "encoding for a retrained ablation", "DEMs");
        let latents = wire(model, &encode_all(model, &dems, &device, &b), config.bits);
        b.finish_and_clear();
        let align = *ablation != Ablation::NoDyt;
        let scorer = LatentScorer { model, latents: &latents, present, align, device: device.clone() };
        let result = evaluate_learned(name, &scorer, truth, &config.place);
        *slot = Some((&result).into());
        methods.push(PlaceMethod { file, legend, result });
    }
    methods
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::model::{ModelConfig, weights};
    use std::path::Path;

    fn saved(config: ModelConfig, dir: &Path) -> FinderNet {
        let model = FinderNet::new(config, &Device::flex());
        weights::save(&model, dir).unwrap();
        model
    }

    /// Retrained ablations are read with what they were trained without; a whole model
    /// given as an ablation, an ablation given as the model, two of one kind and another
    /// DEM grid are refused, each naming what is wrong.
    #[test]
    fn ablation_models_must_say_what_they_lack_and_fit_the_model() {
        let _guard = crate::model::test_rng_lock();
        let root = tempfile::tempdir().unwrap();
        let dir = |name: &str| root.path().join(name);
        let whole = saved(ModelConfig::default(), &dir("whole"));
        let no_dyt = ModelConfig { ablation: Some(Ablation::NoDyt), ..ModelConfig::default() };
        let ablated = saved(no_dyt.clone(), &dir("no_dyt"));
        let mut grid = ModelConfig { ablation: Some(Ablation::NoCanonicalisation), ..ModelConfig::default() };
        grid.dem.cells = 64;
        saved(grid, &dir("grid"));
        let device = Device::flex();
        let got = load_ablations(&whole, &[dir("no_dyt")], &device).unwrap();
        assert_eq!(got.len(), 1);
        assert_eq!(got[0].0, Ablation::NoDyt);
        let message = |dirs: &[PathBuf], model: &FinderNet| match load_ablations(model, dirs, &device) {
            Err(e) => e.to_string(),
            Ok(_) => panic!("{dirs:?} accepted"),
        };
        assert!(message(&[dir("whole")], &whole).contains("not an ablation"));
        assert!(message(&[], &ablated).contains("trained as the ablation NoDyt"));
        assert!(message(&[dir("no_dyt"), dir("no_dyt")], &whole).contains("a second ablation"));
        assert!(message(&[dir("grid")], &whole).contains("DEM grid"));
    }
}
