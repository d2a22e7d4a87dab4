//! The per-scan pipeline an agent runs: canonicalise, build the DEM, encode, quantise.

use burn::prelude::*;
use rayon::prelude::*;

use crate::canon::{CanonError, canonicalise};
use crate::cloud::PointCloud;
use crate::codec::{Keyframe, QuantisedLatent};
use crate::dem::Dem;
use crate::model::{FinderNet, latents_to_vecs};

/// Bits per latent code on the wire by default: 6, the best point of the rate-distortion
/// sweep in `docs/EVALUATION.md` (the same loop detection and closure accuracy as 8 bits
/// on LUF-like sequence 4, with 28 % fewer bytes; 4 bits loses 2 points of closure success).
pub const DEFAULT_BITS: u8 = 6;

/// The keyframe of one scan with its latent quantised to `bits` bits (agent 0, sequence
/// number 0, no stamp or odometry: the caller fills those in), and its DEM.
pub fn keyframe_of(
    model: &FinderNet,
    cloud: &PointCloud,
    bits: u8,
    device: &Device,
) -> Result<(Keyframe, Dem), CanonError> {
    keyframes_of(model, &[cloud], bits, device).swap_remove(0)
}

/// The keyframes of several scans as [`keyframe_of`] makes each, with the canonicaliser and
/// the DEM on rayon's threads and the encoder run once on the batch; a scan without a ground
/// plane gets its own error, in its place.
pub fn keyframes_of(
    model: &FinderNet,
    clouds: &[&PointCloud],
    bits: u8,
    device: &Device,
) -> Vec<Result<(Keyframe, Dem), CanonError>> {
    let grounded: Vec<Result<_, CanonError>> = clouds
        .par_iter()
        .map(|cloud| {
            let c = canonicalise(cloud)?;
            let dem = Dem::from_scan(cloud, &c, model.config.dem);
            Ok((c.ground, dem))
        })
        .collect();
    let dems: Vec<&[f32]> = grounded.iter().flatten().map(|(_, dem)| dem.data.as_slice()).collect();
    let mut latents =
        if dems.is_empty() { Vec::new() } else { latents_to_vecs(model.encode(model.dem_tensor(&dems, device))) }
            .into_iter();
    let side = model.config.latent_side() as u16;
    let shape = [model.config.latent_channels as u16, side, side];
    grounded
        .into_iter()
        .map(|r| {
            let (ground, dem) = r?;
            let latent = latents.next().expect("one latent per encoded DEM");
            // The ground frame as the wire carries it, so the keyframe equals what the broker decodes.
            let keyframe = Keyframe {
                ground: ground.f32_rounded(),
                ..Keyframe::of_latent(QuantisedLatent::quantise_bits(&latent, shape, bits))
            };
            Ok((keyframe, dem))
        })
        .collect()
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::cloud::{read_cloud, real_data_dir};

    /// Scans keyframed in one batch give the keyframes they give one at a time (codes within
    /// one quantisation step: the batched encoder sums in another order), and a scan with
    /// no ground plane gets its own error in its place without stopping the others.
    #[test]
    fn a_batch_gives_each_scan_its_own_keyframe() {
        let device = Device::flex();
        let model = crate::model::weights::embedded(&device).unwrap();
        let root = real_data_dir().join("kitti00_samples");
        let (a, b) =
            (read_cloud(&root.join("000094.bin")).unwrap().cloud, read_cloud(&root.join("000198.bin")).unwrap().cloud);
        let empty = PointCloud::new();
        let batch = keyframes_of(&model, &[&a, &empty, &b], DEFAULT_BITS, &device);
        assert_eq!(batch.len(), 3);
        assert!(matches!(batch[1], Err(CanonError::TooFewPoints { usable: 0, .. })));
        for (cloud, got) in [(&a, &batch[0]), (&b, &batch[2])] {
            let (one, _) = keyframe_of(&model, cloud, DEFAULT_BITS, &device).unwrap();
            let (got, _) = got.as_ref().unwrap();
            assert_eq!((got.ground, got.latent.shape), (one.ground, one.latent.shape));
            let top = f32::from((1u16 << DEFAULT_BITS) as u8 - 1);
            let step = one.latent.ranges.iter().map(|(lo, hi)| hi - lo).fold(0.0, f32::max) / top;
            let worst = got
                .latent
                .dequantise()
                .iter()
                .zip(one.latent.dequantise())
                .map(|(x, y)| (x - y).abs())
                .fold(0.0, f32::max);
            assert!(worst <= step * 1.01, "codes differ by {worst} (step {step})");
        }
    }
}
