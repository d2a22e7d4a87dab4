//! The per-scan pipeline an agent runs: canonicalise, build the DEM, encode, quantise.

use burn::prelude::*;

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
    let c = canonicalise(cloud)?;
    let dem = Dem::from_scan(cloud, &c, model.config.dem);
    let latent = latents_to_vecs(model.encode(model.dem_tensor(&[&dem.data], device))).swap_remove(0);
    let side = model.config.latent_side() as u16;
    let shape = [model.config.latent_channels as u16, side, side];
    // The ground frame as the wire carries it, so the keyframe equals what the broker decodes.
    let keyframe = Keyframe {
        ground: c.ground.f32_rounded(),
        ..Keyframe::of_latent(QuantisedLatent::quantise_bits(&latent, shape, bits))
    };
    Ok((keyframe, dem))
}
