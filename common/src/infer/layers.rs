//! The layers the shipped networks use, on plain feature maps: convolution (as an im2col
//! copy and one matrix product), the 2 x 2 transposed convolution of stride 2, the fully
//! connected layer, ReLU and 2 x 2 max pooling. Each reads its weights from the burn layer
//! it stands for and computes what that layer's `forward` computes.

use burn::nn::conv::{Conv2d, ConvTranspose2d};
use burn::nn::{Linear, PaddingConfig2d};
use burn::prelude::*;
use faer::linalg::matmul::matmul;
use faer::{Accum, MatMut, MatRef, Par};

/// Feature maps of one sample: `c` channels of `h x w`, channel-major, rows inside.
#[derive(Clone, Debug, PartialEq)]
pub struct Planes {
    /// Channels.
    pub c: usize,
    /// Rows.
    pub h: usize,
    /// Columns.
    pub w: usize,
    /// `c * h * w` values.
    pub data: Vec<f32>,
}

impl Planes {
    /// Maps of the given shape holding `data` (which must have `c * h * w` values).
    pub fn new(c: usize, h: usize, w: usize, data: Vec<f32>) -> Self {
        assert_eq!(data.len(), c * h * w, "{c} x {h} x {w} values");
        Self { c, h, w, data }
    }

    /// Values of one map.
    pub fn plane(&self, channel: usize) -> &[f32] {
        &self.data[channel * self.h * self.w..(channel + 1) * self.h * self.w]
    }

    /// `max(x, 0)` of every value.
    pub fn relu(mut self) -> Self {
        self.data.iter_mut().for_each(|v| *v = v.max(0.0));
        self
    }

    /// 2 x 2 max pooling with stride 2 (an odd last row or column is dropped, as burn does).
    pub fn max_pool2(&self) -> Self {
        let (h, w) = (self.h / 2, self.w / 2);
        let mut data = vec![0.0f32; self.c * h * w];
        if data.is_empty() {
            return Self { c: self.c, h, w, data };
        }
        for (ch, dst) in data.chunks_exact_mut(h * w).enumerate() {
            let p = self.plane(ch);
            for (y, out) in dst.chunks_exact_mut(w).enumerate() {
                let r0 = p[2 * y * self.w..][..2 * w].chunks_exact(2);
                let r1 = p[(2 * y + 1) * self.w..][..2 * w].chunks_exact(2);
                for ((o, a), b) in out.iter_mut().zip(r0).zip(r1) {
                    *o = a[0].max(a[1]).max(b[0]).max(b[1]);
                }
            }
        }
        Self { c: self.c, h, w, data }
    }
}

fn values<const D: usize>(t: Tensor<D>) -> Vec<f32> {
    t.into_data().convert::<f32>().try_into_vec::<f32>().expect("f32 weights")
}

/// `out (m x n) += lhs (m x k) * rhs (k x n)`, all row-major, on this thread. Computed as
/// the transposed product (`out^T = rhs^T lhs^T`, the same memory read column-major), so
/// the long side (`n`, the cells) runs along faer's micro-kernel rows and the few channels
/// (`m`) along its columns.
fn gemm_add(out: &mut [f32], lhs: &[f32], rhs: &[f32], m: usize, k: usize, n: usize) {
    let dst = MatMut::from_column_major_slice_mut(out, n, m);
    let a = MatRef::from_column_major_slice(rhs, n, k);
    let b = MatRef::from_column_major_slice(lhs, k, m);
    matmul(dst, Accum::Add, a, b, 1.0f32, Par::Seq);
}

/// A 2-D convolution with a square kernel, one group and no dilation.
#[derive(Clone, Debug)]
pub struct Conv {
    out: usize,
    inp: usize,
    k: usize,
    stride: usize,
    pad: usize,
    /// `out x (inp * k * k)`, row-major.
    weight: Vec<f32>,
    /// Per tap (`ky * k + kx`), its weights `out x inp`, row-major.
    taps: Vec<Vec<f32>>,
    bias: Vec<f32>,
}

impl Conv {
    /// The convolution of a burn layer (panics on a layout the shipped networks do not use:
    /// groups, dilation, a non-square kernel, asymmetric padding).
    pub fn of(layer: &Conv2d) -> Self {
        let [out, inp, kh, kw] = layer.weight.dims();
        assert!(kh == kw && layer.groups == 1 && layer.dilation == [1, 1], "plain square convolution");
        assert_eq!(layer.stride[0], layer.stride[1], "one stride");
        let pad = match layer.padding {
            PaddingConfig2d::Valid => 0,
            PaddingConfig2d::Same => {
                assert!(kh % 2 == 1 && layer.stride[0] == 1, "same padding of an odd kernel");
                kh / 2
            }
            PaddingConfig2d::Explicit(t, l, b, r) => {
                assert!(t == l && l == b && b == r, "symmetric padding");
                t
            }
        };
        let bias = layer.bias.as_ref().map_or_else(|| vec![0.0; out], |b| values(b.val()));
        let weight = values(layer.weight.val());
        let kk = kh * kh;
        let taps = (0..kk).map(|t| (0..out * inp).map(|j| weight[j * kk + t]).collect()).collect();
        Self { out, inp, k: kh, stride: layer.stride[0], pad, weight, taps, bias }
    }

    /// Output channels.
    pub fn out_channels(&self) -> usize {
        self.out
    }

    /// The convolution of `x`.
    pub fn forward(&self, x: &Planes) -> Planes {
        assert_eq!(x.c, self.inp, "input channels");
        let (k, s, p) = (self.k, self.stride, self.pad);
        let oh = (x.h + 2 * p - k) / s + 1;
        let ow = (x.w + 2 * p - k) / s + 1;
        if s == 1 && 2 * p + 1 == k && k > 1 {
            return self.forward_shifted(x);
        }
        let n = oh * ow;
        let mut out = self.biases(n);
        if k == 1 && s == 1 && p == 0 {
            gemm_add(&mut out, &self.weight, &x.data, self.out, self.inp, n);
        } else {
            let cols = self.im2col(x, oh, ow);
            gemm_add(&mut out, &self.weight, &cols, self.out, self.inp * k * k, n);
        }
        Planes { c: self.out, h: oh, w: ow, data: out }
    }

    /// Output maps of `n` values each, every value its channel's bias.
    fn biases(&self, n: usize) -> Vec<f32> {
        let mut out = vec![0.0f32; self.out * n];
        for (map, &b) in out.chunks_exact_mut(n).zip(&self.bias) {
            map.fill(b);
        }
        out
    }

    /// A stride-1 "same" convolution without the im2col copy: the input is padded once, and
    /// each tap is one product of its weights (`out x inp`) with the padded maps shifted by
    /// the tap, read in place (a strided view); outputs are computed on the padded width and
    /// the extra columns dropped.
    fn forward_shifted(&self, x: &Planes) -> Planes {
        let (k, p) = (self.k, self.pad);
        let (ph, pw) = (x.h + 2 * p, x.w + 2 * p);
        let plane = ph * pw;
        // Each tap's view runs k - 1 values past the last map (into columns that are dropped).
        let mut padded = vec![0.0f32; self.inp * plane + k - 1];
        for (c, src) in x.data.chunks_exact(x.h * x.w).enumerate() {
            for (y, row) in src.chunks_exact(x.w).enumerate() {
                let at = c * plane + (y + p) * pw + p;
                padded[at..at + x.w].copy_from_slice(row);
            }
        }
        let len = x.h * pw;
        let mut wide = vec![0.0f32; self.out * len];
        for ky in 0..k {
            for kx in 0..k {
                let taps = &self.taps[ky * k + kx];
                let dst = MatMut::from_column_major_slice_mut(&mut wide, len, self.out);
                let a = MatRef::from_column_major_slice_with_stride(&padded[ky * pw + kx..], len, self.inp, plane);
                let b = MatRef::from_column_major_slice(taps, self.inp, self.out);
                matmul(dst, Accum::Add, a, b, 1.0f32, Par::Seq);
            }
        }
        let mut data = vec![0.0f32; self.out * x.h * x.w];
        for ((map, dst), &b) in wide.chunks_exact(len).zip(data.chunks_exact_mut(x.h * x.w)).zip(&self.bias) {
            for (row, out) in map.chunks_exact(pw).zip(dst.chunks_exact_mut(x.w)) {
                for (o, v) in out.iter_mut().zip(&row[..x.w]) {
                    *o = v + b;
                }
            }
        }
        Planes { c: self.out, h: x.h, w: x.w, data }
    }

    /// The column matrix `(inp * k * k) x (oh * ow)`: row `(i, ky, kx)` holds input map `i`
    /// shifted by the tap, zero outside.
    fn im2col(&self, x: &Planes, oh: usize, ow: usize) -> Vec<f32> {
        let (k, s, p) = (self.k, self.stride, self.pad);
        let mut cols = vec![0.0f32; self.inp * k * k * oh * ow];
        let mut rows = cols.chunks_exact_mut(oh * ow);
        for i in 0..self.inp {
            let plane = x.plane(i);
            for ky in 0..k {
                for kx in 0..k {
                    let row = rows.next().expect("one row per tap");
                    for oy in 0..oh {
                        let Some(iy) = (oy * s + ky).checked_sub(p).filter(|&iy| iy < x.h) else { continue };
                        let src = &plane[iy * x.w..(iy + 1) * x.w];
                        let dst = &mut row[oy * ow..(oy + 1) * ow];
                        if s == 1 {
                            // Columns ox with 0 <= ox + kx - p < w.
                            let lo = p.saturating_sub(kx);
                            let hi = ow.min((x.w + p).saturating_sub(kx));
                            if lo < hi {
                                dst[lo..hi].copy_from_slice(&src[lo + kx - p..hi + kx - p]);
                            }
                        } else {
                            for (ox, d) in dst.iter_mut().enumerate() {
                                if let Some(ix) = (ox * s + kx).checked_sub(p).filter(|&ix| ix < x.w) {
                                    *d = src[ix];
                                }
                            }
                        }
                    }
                }
            }
        }
        cols
    }
}

/// A 2 x 2 transposed convolution of stride 2 without padding: each input cell becomes a
/// 2 x 2 block of the output.
#[derive(Clone, Debug)]
pub struct Upsample2 {
    out: usize,
    inp: usize,
    /// `(out * 4) x inp`, row `(o, dy, dx)`.
    weight: Vec<f32>,
    bias: Vec<f32>,
}

impl Upsample2 {
    /// The transposed convolution of a burn layer (panics on any other layout).
    pub fn of(layer: &ConvTranspose2d) -> Self {
        let [inp, out, kh, kw] = layer.weight.dims();
        assert!(
            [kh, kw] == [2, 2] && layer.stride == [2, 2] && layer.padding == [0, 0] && layer.padding_out == [0, 0],
            "2 x 2 transposed convolution of stride 2"
        );
        assert!(layer.groups == 1 && layer.dilation == [1, 1], "one group, no dilation");
        let w = values(layer.weight.val());
        let mut weight = vec![0.0f32; out * 4 * inp];
        for i in 0..inp {
            for o in 0..out {
                for t in 0..4 {
                    weight[(o * 4 + t) * inp + i] = w[(i * out + o) * 4 + t];
                }
            }
        }
        let bias = layer.bias.as_ref().map_or_else(|| vec![0.0; out], |b| values(b.val()));
        Self { out, inp, weight, bias }
    }

    /// The output, twice as high and wide as `x`.
    pub fn forward(&self, x: &Planes) -> Planes {
        assert_eq!(x.c, self.inp, "input channels");
        let n = x.h * x.w;
        let mut blocks = vec![0.0f32; self.out * 4 * n];
        gemm_add(&mut blocks, &self.weight, &x.data, self.out * 4, self.inp, n);
        let (h, w) = (2 * x.h, 2 * x.w);
        let mut data = vec![0.0f32; self.out * h * w];
        if data.is_empty() {
            return Planes { c: self.out, h, w, data };
        }
        for (o, plane) in data.chunks_exact_mut(h * w).enumerate() {
            let b = self.bias[o];
            for dy in 0..2 {
                // Taps (dy, 0) and (dy, 1) fill the even and odd columns of rows 2 y + dy.
                let left = &blocks[(o * 4 + 2 * dy) * n..][..n];
                let right = &blocks[(o * 4 + 2 * dy + 1) * n..][..n];
                for y in 0..x.h {
                    let row = &mut plane[(2 * y + dy) * w..][..w];
                    let (l, r) = (&left[y * x.w..][..x.w], &right[y * x.w..][..x.w]);
                    for ((pair, &a), &c) in row.chunks_exact_mut(2).zip(l).zip(r) {
                        pair[0] = a + b;
                        pair[1] = c + b;
                    }
                }
            }
        }
        Planes { c: self.out, h, w, data }
    }
}

/// A fully connected layer, `y = x W + b`.
#[derive(Clone, Debug)]
pub struct Dense {
    inp: usize,
    out: usize,
    /// `inp x out`, row-major (burn's layout).
    weight: Vec<f32>,
    bias: Vec<f32>,
}

impl Dense {
    /// The layer of a burn `Linear`.
    pub fn of(layer: &Linear) -> Self {
        let [inp, out] = layer.weight.dims();
        let bias = layer.bias.as_ref().map_or_else(|| vec![0.0; out], |b| values(b.val()));
        Self { inp, out, weight: values(layer.weight.val()), bias }
    }

    /// The outputs of `x` (`inp` values).
    pub fn forward(&self, x: &[f32]) -> Vec<f32> {
        assert_eq!(x.len(), self.inp, "inputs");
        let mut y = self.bias.clone();
        for (xi, row) in x.iter().zip(self.weight.chunks_exact(self.out)) {
            if *xi != 0.0 {
                y.iter_mut().zip(row).for_each(|(y, w)| *y += xi * w);
            }
        }
        y
    }
}
