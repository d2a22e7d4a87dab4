//! A lossless context-model coder for the quantised latent's codes, smaller than zstd on
//! them (the keyframe's `Filter::Context` payload).
//!
//! Each channel is coded as the difference of its codes to the channel's most frequent code
//! (its background: a latent channel's empty cells share one value, not always 0), in
//! channel-major, row-major order. Every difference is binarised: is it zero; its sign
//! (skipped when the background is the lowest or highest code); the Exp-Golomb class of its
//! size, in unary; the class's top bit; the lower bits as they are. Each binary decision
//! has an adaptive probability chosen by a context of the already-coded neighbours: the
//! left, upper, upper-left and upper-right differences, and the same cell of the earlier
//! channel with the most non-background cells (latent channels share the scene's
//! structure). The probabilities are integer counts, so encoder and decoder agree on every
//! machine, and the bits go through `constriction`'s range coder.
//!
//! Payload layout: one background code per channel, then the range coder's 32-bit words,
//! little-endian. The design was chosen on development keyframes (KITTI 00 frames 0-5 and
//! world 5); `scripts/keyframe_sizes.py` measures it on the real scans (`docs/EVALUATION.md`).

use std::borrow::Borrow;
use std::num::NonZeroU16;

use constriction::stream::model::{DecoderModel, EncoderModel, EntropyModel};
use constriction::stream::queue::{DefaultRangeDecoder, DefaultRangeEncoder};
use constriction::stream::{Decode, Encode};

use super::quantise::QuantisedLatent;

/// Fixed-point precision of the coder's probabilities (bits).
const PRECISION: usize = 15;
const ONE: u32 = 1 << PRECISION;
/// Adaptive counts: start, step, and the total above which both are halved (a window of
/// about 60 recent decisions).
const COUNT_START: u16 = 2;
const COUNT_STEP: u16 = 5;
const COUNT_LIMIT: u16 = 300;

/// Why a context-coded payload does not decode.
#[derive(Debug, thiserror::Error, PartialEq, Eq)]
pub enum ContextError {
    /// Shorter than its per-channel background codes.
    #[error("payload of {len} bytes has no room for {channels} background codes")]
    NoBackgrounds {
        /// Payload bytes.
        len: usize,
        /// Channels in the shape.
        channels: usize,
    },
    /// The coded words are not whole 32-bit words.
    #[error("coded stream of {0} bytes is not whole 32-bit words")]
    OddLength(usize),
    /// Coded words are left over after the last code (more than the one word the range
    /// decoder may have read ahead).
    #[error("coded stream goes on after the last code")]
    Trailing,
    /// A background or a decoded code does not fit in the message's bit width.
    #[error("code {code} does not fit in {bits} bits")]
    OutOfRange {
        /// The code.
        code: i32,
        /// Bits per code.
        bits: u8,
    },
}

/// Compress `codes` (channel-major `shape`); `None` when a code does not fit in `bits`
/// bits or the codes are not the shape's.
pub fn compress(codes: &[u8], shape: [u16; 3], bits: u8) -> Option<Vec<u8>> {
    let plane = shape[1] as usize * shape[2] as usize;
    let fits = codes.len() == shape[0] as usize * plane && codes.iter().all(|&k| i32::from(k) <= max_code(bits));
    if !fits || plane == 0 {
        return None;
    }
    let backgrounds: Vec<u8> = codes.chunks_exact(plane).map(most_frequent).collect();
    let mut coder = Encoder(DefaultRangeEncoder::new());
    code_latent(&mut coder, shape, bits, &backgrounds, Some(codes)).ok()?;
    let words = coder.0.into_compressed().unwrap_or_else(|never| match never {});
    let mut out = backgrounds;
    out.extend(words.iter().flat_map(|w| w.to_le_bytes()));
    Some(out)
}

/// Decompress a payload of [`compress`] for `shape` and `bits`.
pub fn decompress(payload: &[u8], shape: [u16; 3], bits: u8) -> Result<Vec<u8>, ContextError> {
    let channels = shape[0] as usize;
    if payload.len() < channels {
        return Err(ContextError::NoBackgrounds { len: payload.len(), channels });
    }
    let (backgrounds, stream) = payload.split_at(channels);
    let top = max_code(bits);
    if let Some(&b) = backgrounds.iter().find(|&&b| i32::from(b) > top) {
        return Err(ContextError::OutOfRange { code: b.into(), bits });
    }
    if stream.len() % 4 != 0 {
        return Err(ContextError::OddLength(stream.len()));
    }
    let words: Vec<u32> = stream.chunks_exact(4).map(|w| u32::from_le_bytes([w[0], w[1], w[2], w[3]])).collect();
    let decoder = DefaultRangeDecoder::from_compressed(words).unwrap_or_else(|never| match never {});
    let mut coder = Decoder(decoder);
    let codes = code_latent(&mut coder, shape, bits, backgrounds, None)?;
    if !coder.0.maybe_exhausted() {
        return Err(ContextError::Trailing);
    }
    Ok(codes)
}

fn max_code(bits: u8) -> i32 {
    i32::from(QuantisedLatent::max_code(bits))
}

/// The most frequent value (the smallest of equals).
fn most_frequent(values: &[u8]) -> u8 {
    let mut counts = [0u32; 256];
    values.iter().for_each(|&v| counts[v as usize] += 1);
    (0..=255u8).max_by_key(|&v| (counts[v as usize], std::cmp::Reverse(v))).unwrap_or(0)
}

/// One binary decision's probability of `true`, adapted from counts.
#[derive(Clone, Copy)]
struct Adaptive {
    counts: [u16; 2],
}

impl Default for Adaptive {
    fn default() -> Self {
        Self { counts: [COUNT_START; 2] }
    }
}

impl Adaptive {
    fn model(&self) -> BitModel {
        let [f, t] = self.counts.map(u32::from);
        let p = ((t << PRECISION) / (f + t)).clamp(1, ONE - 1);
        BitModel { p_true: p as u16 }
    }

    fn update(&mut self, bit: bool) {
        self.counts[bit as usize] += COUNT_STEP;
        if self.counts[0] + self.counts[1] > COUNT_LIMIT {
            self.counts = self.counts.map(|c| c.div_ceil(2));
        }
    }
}

/// A two-symbol entropy model for the range coder: `false` below, `true` above.
#[derive(Clone, Copy)]
struct BitModel {
    p_true: u16,
}

impl BitModel {
    const EVEN: Self = Self { p_true: (ONE / 2) as u16 };

    fn p_false(&self) -> u16 {
        (ONE - u32::from(self.p_true)) as u16
    }
}

impl EntropyModel<PRECISION> for BitModel {
    type Symbol = bool;
    type Probability = u16;
}

impl EncoderModel<PRECISION> for BitModel {
    fn left_cumulative_and_probability(&self, symbol: impl Borrow<bool>) -> Option<(u16, NonZeroU16)> {
        if *symbol.borrow() {
            Some((self.p_false(), NonZeroU16::new(self.p_true)?))
        } else {
            Some((0, NonZeroU16::new(self.p_false())?))
        }
    }
}

impl DecoderModel<PRECISION> for BitModel {
    fn quantile_function(&self, quantile: u16) -> (bool, u16, NonZeroU16) {
        let p_false = self.p_false();
        // Both probabilities are at least 1 (`Adaptive::model` clamps them).
        if quantile < p_false {
            (false, 0, NonZeroU16::new(p_false).expect("clamped"))
        } else {
            (true, p_false, NonZeroU16::new(self.p_true).expect("clamped"))
        }
    }
}

/// One side of the coder: the encoder writes the bit it is given and returns it, the
/// decoder ignores it and returns the bit it reads. One traversal serves both.
trait BitCoder {
    fn code(&mut self, model: BitModel, bit: bool) -> bool;

    fn adaptive(&mut self, state: &mut Adaptive, bit: bool) -> bool {
        let got = self.code(state.model(), bit);
        state.update(got);
        got
    }
}

struct Encoder(DefaultRangeEncoder);

impl BitCoder for Encoder {
    fn code(&mut self, model: BitModel, bit: bool) -> bool {
        self.0.encode_symbol(bit, model).expect("a vector backend does not fail and both symbols have mass");
        bit
    }
}

struct Decoder(DefaultRangeDecoder);

impl BitCoder for Decoder {
    fn code(&mut self, model: BitModel, _bit: bool) -> bool {
        // With one precision throughout, the range decoder maps any bits to some symbol;
        // damage shows as wrong codes, which the caller's range check and the CRC catch.
        self.0.decode_symbol(model).unwrap_or(false)
    }
}

/// Buckets of a size: 0 for 0, then 1 + floor(log2), at most 6.
fn bucket(m: i32) -> usize {
    if m <= 0 { 0 } else { (1 + m.ilog2() as usize).min(6) }
}

const SIGN_SUMS: usize = 5;
const MAGNITUDES: usize = 7;
const CROSS: usize = 6;
/// Exp-Golomb classes of a size up to 8 bits.
const CLASSES: usize = 8;

/// A channel's adaptive probabilities, by decision and context.
struct ChannelModels {
    /// Zero or not: neighbours not zero (0-4) x cross bucket x bucket of |left| + |up|.
    zero: Vec<Adaptive>,
    /// Positive or not: sum of the left and upper signs x the cross cell's sign.
    sign: Vec<Adaptive>,
    /// Exp-Golomb class in unary: sign x neighbour magnitude x cross bucket x position.
    class: Vec<Adaptive>,
    /// The class's top bit: sign x class.
    top: Vec<Adaptive>,
}

impl ChannelModels {
    fn new() -> Self {
        Self {
            zero: vec![Adaptive::default(); 5 * CROSS * MAGNITUDES],
            sign: vec![Adaptive::default(); SIGN_SUMS * 3],
            class: vec![Adaptive::default(); 2 * MAGNITUDES * CROSS * CLASSES],
            top: vec![Adaptive::default(); 2 * CLASSES],
        }
    }
}

/// Of the channels coded so far (`not_zero[k]`: channel k's differences that are not zero),
/// the one most often not zero, when more than one cell in twenty is: its cell at the same
/// place is a context. Ties go to the later channel.
fn cross_reference(not_zero: &[usize], plane: usize) -> Option<usize> {
    let (count, k) = not_zero.iter().enumerate().map(|(k, &n)| (n, k)).max()?;
    (count * 20 > plane).then_some(k)
}

/// Code (or decode, with `codes` `None`) every channel; returns the codes.
fn code_latent(
    coder: &mut impl BitCoder,
    shape: [u16; 3],
    bits: u8,
    backgrounds: &[u8],
    codes: Option<&[u8]>,
) -> Result<Vec<u8>, ContextError> {
    let [_, h, w] = shape.map(usize::from);
    let plane = h * w;
    let top = max_code(bits);
    let mut planes: Vec<Vec<i32>> = Vec::with_capacity(backgrounds.len());
    let mut not_zero: Vec<usize> = Vec::with_capacity(backgrounds.len());
    let mut out = Vec::with_capacity(plane * backgrounds.len());
    for (c, &background) in backgrounds.iter().enumerate() {
        let background = i32::from(background);
        let reference = cross_reference(&not_zero, plane).map(|k| &planes[k]);
        let mut models = ChannelModels::new();
        let mut diffs = vec![0i32; plane];
        for y in 0..h {
            for x in 0..w {
                let at = |dy: isize, dx: isize| -> i32 {
                    let (yy, xx) = (y as isize + dy, x as isize + dx);
                    if yy < 0 || xx < 0 || xx >= w as isize { 0 } else { diffs[yy as usize * w + xx as usize] }
                };
                let context = Neighbours {
                    left: at(0, -1),
                    up: at(-1, 0),
                    up_left: at(-1, -1),
                    up_right: at(-1, 1),
                    cross: reference.map(|r| r[y * w + x]),
                };
                let wanted = codes.map_or(0, |k| i32::from(k[c * plane + y * w + x]) - background);
                let d = code_difference(coder, &mut models, &context, (background, top), wanted);
                let code = background + d;
                if !(0..=top).contains(&code) {
                    return Err(ContextError::OutOfRange { code, bits });
                }
                diffs[y * w + x] = d;
                out.push(code as u8);
            }
        }
        not_zero.push(diffs.iter().filter(|&&d| d != 0).count());
        planes.push(diffs);
    }
    Ok(out)
}

/// The already-coded differences around a cell.
struct Neighbours {
    left: i32,
    up: i32,
    up_left: i32,
    up_right: i32,
    cross: Option<i32>,
}

/// Code one difference `d` (the encoder's; the decoder's is ignored) to the background, of
/// a code in `0..=top`; returns the difference coded.
fn code_difference(
    coder: &mut impl BitCoder,
    models: &mut ChannelModels,
    n: &Neighbours,
    (background, top): (i32, i32),
    d: i32,
) -> i32 {
    let around = [n.left, n.up, n.up_left, n.up_right];
    let not_zero = around.iter().filter(|&&v| v != 0).count();
    let cross = n.cross.map_or(0, |v| 1 + bucket(v.abs()).min(4));
    let near = bucket(n.left.abs() + n.up.abs());
    if coder.adaptive(&mut models.zero[(not_zero * CROSS + cross) * MAGNITUDES + near], d == 0) {
        return 0;
    }
    let positive = if background == 0 {
        true
    } else if background == top {
        false
    } else {
        let signs = (n.left.signum() + n.up.signum() + 2) as usize;
        let cross_sign = (n.cross.map_or(0, i32::signum) + 1) as usize;
        coder.adaptive(&mut models.sign[signs * 3 + cross_sign], d > 0)
    };
    let side = positive as usize;
    let size = d.unsigned_abs();
    let magnitude = bucket((2 * n.left.abs() + 2 * n.up.abs() + n.up_left.abs() + n.up_right.abs()) / 4);
    // Class k holds sizes 2^k .. 2^(k+1) - 1; the largest class ends the unary code.
    let last = (top.max(1).ilog2()) as usize;
    let wanted_class = size.checked_ilog2().unwrap_or(0) as usize;
    let mut class = 0;
    while class < last {
        let slot = ((side * MAGNITUDES + magnitude) * CROSS + cross) * CLASSES + class;
        if coder.adaptive(&mut models.class[slot], wanted_class == class) {
            break;
        }
        class += 1;
    }
    let mut rest = 0u32;
    let wanted_rest = size.saturating_sub(1 << class);
    for t in (0..class).rev() {
        let bit = (wanted_rest >> t) & 1 == 1;
        let got = if t + 1 == class {
            coder.adaptive(&mut models.top[side * CLASSES + class], bit)
        } else {
            coder.code(BitModel::EVEN, bit)
        };
        rest = rest << 1 | u32::from(got);
    }
    let size = ((1u32 << class) + rest) as i32;
    if positive { size } else { -size }
}

#[cfg(test)]
mod tests {
    use super::*;
    use proptest::prelude::*;

    /// A latent-like plane: a background, a smooth blob, a dead channel.
    fn latent_like() -> (Vec<u8>, [u16; 3]) {
        let shape = [3u16, 16, 16];
        let mut codes = Vec::new();
        for c in 0..3 {
            for y in 0..16i32 {
                for x in 0..16i32 {
                    let r2 = (x - 8) * (x - 8) + (y - 6) * (y - 6);
                    codes.push(match c {
                        0 if r2 < 20 => (40 - r2) as u8,
                        0 => 1,
                        1 => 11 + ((x * y) % 7) as u8,
                        _ => 0,
                    });
                }
            }
        }
        (codes, shape)
    }

    #[test]
    fn round_trip_of_a_latent_like_plane() {
        let (codes, shape) = latent_like();
        let payload = compress(&codes, shape, 6).unwrap();
        assert_eq!(decompress(&payload, shape, 6).unwrap(), codes);
        assert_eq!(&payload[..3], &[1, 11, 0], "each channel's background is its most frequent code");
    }

    #[test]
    fn codes_wider_than_the_bit_width_are_not_context_coded() {
        let (mut codes, shape) = latent_like();
        assert!(compress(&codes, shape, 5).is_none(), "a code of 40 needs 6 bits");
        codes.pop();
        assert!(compress(&codes, shape, 6).is_none(), "one code short of the shape");
    }

    #[test]
    fn bad_payloads_are_refused_by_name() {
        let (codes, shape) = latent_like();
        let payload = compress(&codes, shape, 6).unwrap();
        assert_eq!(decompress(&payload[..2], shape, 6), Err(ContextError::NoBackgrounds { len: 2, channels: 3 }));
        assert_eq!(
            decompress(&payload[..payload.len() - 1], shape, 6),
            Err(ContextError::OddLength(payload.len() - 4))
        );
        // Two words more than the stream: the decoder reads at most one word ahead.
        let mut padded = payload.clone();
        padded.extend([0x5a; 8]);
        assert_eq!(decompress(&padded, shape, 6), Err(ContextError::Trailing));
        let mut wide = payload.clone();
        wide[0] = 64;
        assert_eq!(decompress(&wide, shape, 6), Err(ContextError::OutOfRange { code: 64, bits: 6 }));
    }

    proptest! {
        /// Any codes of any width round-trip.
        #[test]
        fn any_codes_round_trip(bits in 1u8..=8, h in 1u16..9, w in 1u16..9, c in 1u16..4, seed in any::<u64>()) {
            let n = c as usize * h as usize * w as usize;
            let top = max_code(bits) as u64;
            let mut s = seed | 1;
            let codes: Vec<u8> = (0..n).map(|_| { s ^= s << 13; s ^= s >> 7; s ^= s << 17; (s % (top + 1)) as u8 }).collect();
            let shape = [c, h, w];
            prop_assert_eq!(decompress(&compress(&codes, shape, bits).unwrap(), shape, bits).unwrap(), codes);
        }

        /// Arbitrary bytes decode to an error or to codes of the shape within the width,
        /// never a panic.
        #[test]
        fn arbitrary_payloads_never_panic(payload in proptest::collection::vec(any::<u8>(), 0..200), bits in 1u8..=8) {
            let shape = [2u16, 8, 8];
            if let Ok(codes) = decompress(&payload, shape, bits) {
                prop_assert_eq!(codes.len(), 128);
                prop_assert!(codes.iter().all(|&k| i32::from(k) <= max_code(bits)));
            }
        }
    }
}
