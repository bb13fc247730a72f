//! Tiny fully connected networks without biases (as tiny-cuda-nn's fully
//! fused MLP), evaluated batch-major over chunks of samples: each layer is a
//! small matrix product `Y[n x out] = act(X[n x in] W^T)`.
//!
//! Parameters: layer after layer, each a row-major `out x in` matrix
//! (`W[o * in + i]`), input layer first.

use crate::config::{Activation, MlpConfig};
use crate::rng::Pcg32;

/// One dense layer within the network's parameter slice.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Layer {
    /// Inputs of the layer.
    pub n_in: usize,
    /// Outputs of the layer.
    pub n_out: usize,
    /// Offset of the weights within the network's parameters.
    pub offset: usize,
}

/// A fully connected network without biases: its shape, not its weights
/// (those live in the caller's parameter slice, laid out as the module docs
/// say).
#[derive(Clone, Debug, PartialEq)]
pub struct Mlp {
    /// Inputs of the network.
    pub n_in: usize,
    /// Outputs of the network.
    pub n_out: usize,
    /// The layers, input layer first (`n_hidden_layers + 1` of them).
    pub layers: Vec<Layer>,
    /// Activation after every layer but the last.
    pub hidden_activation: Activation,
    /// Activation after the last layer.
    pub output_activation: Activation,
    /// Total weights of all layers.
    pub n_params: usize,
}

/// Per-chunk activations of a network, kept for the backward pass.
#[derive(Default, Clone)]
pub struct MlpScratch {
    /// Output of each layer (post-activation), `n x n_out(layer)`.
    pub acts: Vec<Vec<f32>>,
    /// Gradients, two ping-pong buffers.
    grad_a: Vec<f32>,
    grad_b: Vec<f32>,
    /// Transposed weights of the layer being evaluated (SIMD forward).
    wt: Vec<f32>,
    n: usize,
    /// `Some(key)`: inference in bfloat16 on AMX tiles where the CPU has
    /// them (see the crate-internal `mlp_amx`): the output only, no hidden
    /// activations, so no backward. The weights packed for the tiles are
    /// kept while the key stays the same: the caller promises the same
    /// weights for the same key. Off by default; the interactive render
    /// turns it on, with a key of its own per call.
    pub bf16: Option<u64>,
    /// Whether the last forward ran in bfloat16.
    ran_bf16: bool,
    #[cfg(target_arch = "x86_64")]
    amx: crate::mlp_amx::AmxScratch,
}

impl MlpScratch {
    /// The network's output of the last forward pass (`n x n_out`).
    pub fn output(&self) -> &[f32] {
        self.acts.last().map(|v| v.as_slice()).unwrap_or(&[])
    }
}

#[inline(always)]
fn activate(a: Activation, x: f32) -> f32 {
    match a {
        Activation::None => x,
        Activation::ReLU => x.max(0.0),
        Activation::Sigmoid => 1.0 / (1.0 + (-x).exp()),
        Activation::Exponential => x.exp(),
        Activation::Softplus => {
            if x > 15.0 {
                x
            } else {
                x.exp().ln_1p()
            }
        }
    }
}

/// d act / d x, written in terms of the activation's output y.
#[inline(always)]
fn activation_grad(a: Activation, y: f32) -> f32 {
    match a {
        Activation::None => 1.0,
        Activation::ReLU => (y > 0.0) as u32 as f32,
        Activation::Sigmoid => y * (1.0 - y),
        Activation::Exponential => y,
        Activation::Softplus => -(-y).exp_m1(),
    }
}

/// `C[m x n] = alpha * A B + beta * C` with general strides.
#[inline]
#[allow(clippy::too_many_arguments)]
fn gemm(
    m: usize,
    k: usize,
    n: usize,
    a: &[f32],
    rsa: usize,
    csa: usize,
    b: &[f32],
    rsb: usize,
    csb: usize,
    beta: f32,
    c: &mut [f32],
    rsc: usize,
) {
    if m == 0 || n == 0 {
        return;
    }
    assert!(a.len() > (m - 1) * rsa + (k.max(1) - 1) * csa || k == 0);
    assert!(b.len() > (k.max(1) - 1) * rsb + (n - 1) * csb || k == 0);
    assert!(c.len() > (m - 1) * rsc + (n - 1));
    // SAFETY: the asserts above bound every element the product touches.
    unsafe {
        matrixmultiply::sgemm(
            m,
            k,
            n,
            1.0,
            a.as_ptr(),
            rsa as isize,
            csa as isize,
            b.as_ptr(),
            rsb as isize,
            csb as isize,
            beta,
            c.as_mut_ptr(),
            rsc as isize,
            1,
        );
    }
}

/// `dx = dz W` for layer `l` over `n` samples (`dz` is `n x l.n_out`, `dx`
/// `n x l.n_in`): the forward's microkernel where it runs on AVX2
/// (`wt` is its scratch), `matrixmultiply` otherwise.
fn input_grad(kernel: Kernel, n: usize, l: Layer, dz: &[f32], w: &[f32], dx: &mut [f32], wt: &mut Vec<f32>) {
    #[cfg(target_arch = "x86_64")]
    if kernel == Kernel::Avx2 {
        assert!(Kernel::Avx2.available());
        // SAFETY: the CPU supports AVX2 and FMA (asserted above); the kernel
        // asserts the bounds of its slices itself.
        unsafe { x86_avx2::times_avx2(n, l.n_out, l.n_in, dz, l.n_out, w, dx, wt) };
        return;
    }
    let _ = (kernel, wt);
    gemm(n, l.n_out, l.n_in, dz, l.n_out, 1, w, l.n_in, 1, 0.0, dx, l.n_in);
}

/// The code that evaluates a forward layer.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
enum Kernel {
    /// `matrixmultiply` (any CPU), then the activation.
    Gemm,
    /// Broadcast-FMA microkernel on AVX-512F, activation fused (x86-64).
    Avx512,
    /// Its twin on AVX2 + FMA (8-wide vectors, 16 registers): the same
    /// products summed in the same order, so bit-identical to `Avx512`.
    Avx2,
}

impl Kernel {
    /// The fastest kernel this CPU runs (detected once, then a cached
    /// load); `NGP_NO_SIMD=1` in the environment picks the portable
    /// `matrixmultiply` path (CI runs the suite so once, so that every path
    /// is exercised somewhere).
    fn best() -> Kernel {
        static BEST: std::sync::OnceLock<Kernel> = std::sync::OnceLock::new();
        *BEST.get_or_init(|| {
            if crate::simd_disabled() {
                return Kernel::Gemm;
            }
            [Kernel::Avx512, Kernel::Avx2].into_iter().find(|k| k.available()).unwrap_or(Kernel::Gemm)
        })
    }

    fn available(self) -> bool {
        match self {
            Kernel::Gemm => true,
            #[cfg(target_arch = "x86_64")]
            Kernel::Avx512 => std::is_x86_feature_detected!("avx512f"),
            #[cfg(target_arch = "x86_64")]
            Kernel::Avx2 => std::is_x86_feature_detected!("avx2") && std::is_x86_feature_detected!("fma"),
            #[cfg(not(target_arch = "x86_64"))]
            Kernel::Avx512 | Kernel::Avx2 => false,
        }
    }
}

/// One layer: `y[n x n_out] = act(x W^T)` with `x[i * ldx + j]` and `W`
/// row-major `n_out x n_in`. `wt` is scratch for the SIMD kernels.
#[allow(clippy::too_many_arguments)]
fn layer_forward(
    kernel: Kernel,
    n: usize,
    n_in: usize,
    n_out: usize,
    x: &[f32],
    ldx: usize,
    w: &[f32],
    y: &mut [f32],
    act: Activation,
    wt: &mut Vec<f32>,
) {
    if n == 0 || n_out == 0 {
        return;
    }
    let fused_relu = match kernel {
        Kernel::Gemm => {
            gemm(n, n_in, n_out, x, ldx, 1, w, 1, n_in, 0.0, y, n_out);
            false
        }
        Kernel::Avx512 => {
            #[cfg(target_arch = "x86_64")]
            {
                assert!(Kernel::Avx512.available());
                // SAFETY: the CPU supports AVX-512F (asserted above); the
                // kernel asserts the bounds of its slices itself.
                unsafe { x86::forward_avx512(n, n_in, n_out, x, ldx, w, y, act == Activation::ReLU, wt) };
            }
            #[cfg(not(target_arch = "x86_64"))]
            unreachable!("AVX-512 kernel on a non-x86 CPU");
            true
        }
        Kernel::Avx2 => {
            #[cfg(target_arch = "x86_64")]
            {
                assert!(Kernel::Avx2.available());
                // SAFETY: the CPU supports AVX2 and FMA (asserted above);
                // the kernel asserts the bounds of its slices itself.
                unsafe { x86_avx2::forward_avx2(n, n_in, n_out, x, ldx, w, y, act == Activation::ReLU, wt) };
            }
            #[cfg(not(target_arch = "x86_64"))]
            unreachable!("AVX2 kernel on a non-x86 CPU");
            true
        }
    };
    if act != Activation::None && !(fused_relu && act == Activation::ReLU) {
        for v in &mut y[..n * n_out] {
            *v = activate(act, *v);
        }
    }
}

/// Hand-written forward kernels for x86-64: no packing of X (rows are read
/// in place with their stride), `W` transposed once per call into
/// `wt[k * ldw + o]` (`ldw` = `n_out` rounded up to 16, zero padded, 64-byte
/// aligned), and a register-blocked microkernel of R rows x NV 16-wide
/// column vectors that broadcasts `x[r][k]` and FMAs it with row k of `wt`.
#[cfg(target_arch = "x86_64")]
mod x86 {
    use std::arch::x86_64::*;

    /// Lanes `0..rem.min(16)` set.
    #[inline(always)]
    fn lane_mask(rem: usize) -> __mmask16 {
        if rem >= 16 { 0xffff } else { ((1u32 << rem) - 1) as __mmask16 }
    }

    /// Fills `buf` with `W^T` (see the module doc); returns (offset of the
    /// aligned start within `buf`, ldw).
    #[target_feature(enable = "avx512f")]
    fn transpose(w: &[f32], n_in: usize, n_out: usize, buf: &mut Vec<f32>) -> (usize, usize) {
        let ldw = n_out.div_ceil(16) * 16;
        assert!(w.len() >= n_in * n_out);
        assert!(n_in * n_out <= i32::MAX as usize);
        buf.clear();
        buf.resize(n_in * ldw + 16, 0.0);
        let off = buf.as_ptr().align_offset(64).min(16);
        let wt = &mut buf[off..off + n_in * ldw];
        let lanes = _mm512_setr_epi32(0, 1, 2, 3, 4, 5, 6, 7, 8, 9, 10, 11, 12, 13, 14, 15);
        let nin = _mm512_set1_epi32(n_in as i32);
        for c in (0..ldw).step_by(16) {
            let m = lane_mask(n_out - c);
            let rows = _mm512_mullo_epi32(_mm512_add_epi32(lanes, _mm512_set1_epi32(c as i32)), nin);
            for k in 0..n_in {
                let idx = _mm512_add_epi32(rows, _mm512_set1_epi32(k as i32));
                // SAFETY: only lanes o = c + l < n_out are gathered (mask m),
                // at o * n_in + k < n_out * n_in <= w.len() (asserted; no i32
                // overflow, asserted); the store writes wt[k * ldw + c ..
                // + 16], within wt (c + 16 <= ldw, k < n_in).
                unsafe {
                    let g = _mm512_mask_i32gather_ps::<4>(_mm512_setzero_ps(), m, idx, w.as_ptr());
                    _mm512_storeu_ps(wt.as_mut_ptr().add(k * ldw + c), g);
                }
            }
        }
        (off, ldw)
    }

    /// `y = x W^T` (then max(0, .) if `relu`) for `n` rows, any shape.
    #[target_feature(enable = "avx512f")]
    #[allow(clippy::too_many_arguments)]
    pub(super) fn forward_avx512(
        n: usize,
        n_in: usize,
        n_out: usize,
        x: &[f32],
        ldx: usize,
        w: &[f32],
        y: &mut [f32],
        relu: bool,
        buf: &mut Vec<f32>,
    ) {
        if n == 0 || n_out == 0 {
            return;
        }
        assert!(ldx >= n_in && x.len() >= (n - 1) * ldx + n_in);
        assert!(y.len() >= n * n_out);
        let (off, ldw) = transpose(w, n_in, n_out, buf);
        let wt = &buf[off..off + n_in * ldw];
        let p = Panel { x, ldx, n_in, wt, ldw, n_out, relu };
        // Column blocks of up to 64 (4 vectors); rows per block so that
        // R * NV accumulators + NV weight vectors + 1 broadcast fit in 32
        // registers.
        let mut c0 = 0;
        while c0 < n_out {
            match (n_out - c0).min(64).div_ceil(16) {
                1 => p.cols::<1, 16>(n, c0, y),
                2 => p.cols::<2, 12>(n, c0, y),
                3 => p.cols::<3, 8>(n, c0, y),
                _ => p.cols::<4, 6>(n, c0, y),
            }
            c0 += 64;
        }
    }

    /// One layer's operands.
    struct Panel<'a> {
        x: &'a [f32],
        ldx: usize,
        n_in: usize,
        wt: &'a [f32],
        ldw: usize,
        n_out: usize,
        relu: bool,
    }

    impl Panel<'_> {
        /// Columns `c0 .. c0 + 16 NV` (clipped to n_out) of all `n` rows.
        #[target_feature(enable = "avx512f")]
        #[inline]
        fn cols<const NV: usize, const R: usize>(&self, n: usize, c0: usize, y: &mut [f32]) {
            if n >= R {
                let mut i = 0;
                while i + R <= n {
                    self.rows::<NV, R>(i, c0, y);
                    i += R;
                }
                if i < n {
                    // The last rows as one more full block that overlaps the
                    // previous one (those rows are written twice, equal).
                    self.rows::<NV, R>(n - R, c0, y);
                }
            } else {
                for i in 0..n {
                    self.rows::<NV, 1>(i, c0, y);
                }
            }
        }

        /// Rows `i0 .. i0 + R`, columns `c0 .. c0 + 16 NV` (clipped).
        #[target_feature(enable = "avx512f")]
        #[inline]
        fn rows<const NV: usize, const R: usize>(&self, i0: usize, c0: usize, y: &mut [f32]) {
            let (ldx, ldw, n_in, n_out) = (self.ldx, self.ldw, self.n_in, self.n_out);
            // Vectors 0..NV-1 are full columns, the last has 1..=16 lanes.
            assert!(NV >= 1 && c0 + 16 * (NV - 1) < n_out && c0 + 16 * NV <= ldw);
            assert!(self.x.len() >= (i0 + R - 1) * ldx + n_in && ldx >= n_in);
            assert!(self.wt.len() >= n_in * ldw);
            assert!(y.len() >= (i0 + R) * n_out);
            let m = lane_mask(n_out - c0 - 16 * (NV - 1));
            let mut acc = [[_mm512_setzero_ps(); NV]; R];
            let xp = self.x.as_ptr();
            let wp = self.wt.as_ptr();
            for k in 0..n_in {
                let mut wv = [_mm512_setzero_ps(); NV];
                for (v, wv) in wv.iter_mut().enumerate() {
                    // SAFETY: k * ldw + c0 + 16 v + 16 <= n_in * ldw <=
                    // wt.len() (asserted: c0 + 16 NV <= ldw, k < n_in).
                    *wv = unsafe { _mm512_loadu_ps(wp.add(k * ldw + c0 + 16 * v)) };
                }
                for (r, acc) in acc.iter_mut().enumerate() {
                    // SAFETY: (i0 + r) * ldx + k < (i0 + R - 1) * ldx + n_in
                    // <= x.len() (asserted).
                    let b = _mm512_set1_ps(unsafe { *xp.add((i0 + r) * ldx + k) });
                    for v in 0..NV {
                        acc[v] = _mm512_fmadd_ps(b, wv[v], acc[v]);
                    }
                }
            }
            let zero = _mm512_setzero_ps();
            let yp = y.as_mut_ptr();
            for (r, acc) in acc.iter().enumerate() {
                for (v, &a) in acc.iter().enumerate() {
                    let a = if self.relu { _mm512_max_ps(a, zero) } else { a };
                    let o = (i0 + r) * n_out + c0 + 16 * v;
                    // SAFETY: full vectors (v < NV - 1) write o .. o + 16 <=
                    // (i0 + r) * n_out + n_out; the last writes only its
                    // mask's lanes, below n_out too (masked-off lanes are
                    // neither written nor faulted on); all < y.len()
                    // (asserted).
                    unsafe {
                        if v + 1 < NV {
                            _mm512_storeu_ps(yp.add(o), a);
                        } else {
                            _mm512_mask_storeu_ps(yp.add(o), m, a);
                        }
                    }
                }
            }
        }
    }
}

/// The AVX2 + FMA twin of [`x86`]'s kernel: `W` transposed once per
/// call into `wt[k * ldw + o]` (`ldw` = `n_out` rounded up to 8, zero
/// padded), and a microkernel of R rows x NV 8-wide column vectors (R * NV
/// accumulators + NV weight vectors + 1 broadcast within 16 registers)
/// that FMAs `x[r][k]` with row k of `wt`, k in order: each output is the
/// same chain of FMAs as the AVX-512 kernel's, so the results are equal.
#[cfg(target_arch = "x86_64")]
mod x86_avx2 {
    use std::arch::x86_64::*;

    /// Lanes `0..rem.min(8)` set, as `maskstore` wants them.
    #[target_feature(enable = "avx2")]
    fn lane_mask(rem: usize) -> __m256i {
        let lanes = _mm256_setr_epi32(0, 1, 2, 3, 4, 5, 6, 7);
        _mm256_cmpgt_epi32(_mm256_set1_epi32(rem.min(8) as i32), lanes)
    }

    /// Fills `buf` with `W^T` (see the module doc); returns (offset of the
    /// 32-byte aligned start within `buf`, ldw). Whole 8 x 8 tiles are
    /// transposed in registers, the edges one value at a time.
    #[target_feature(enable = "avx2")]
    pub(super) fn transpose(w: &[f32], n_in: usize, n_out: usize, buf: &mut Vec<f32>) -> (usize, usize) {
        let ldw = n_out.div_ceil(8) * 8;
        assert!(w.len() >= n_in * n_out);
        buf.clear();
        buf.resize(n_in * ldw + 8, 0.0);
        let off = buf.as_ptr().align_offset(32).min(8);
        let wt = &mut buf[off..off + n_in * ldw];
        let (o8, k8) = (n_out / 8 * 8, n_in / 8 * 8);
        for o in (0..o8).step_by(8) {
            for k in (0..k8).step_by(8) {
                // SAFETY: reads rows o .. o + 8 < n_out at k .. k + 8 <= n_in
                // of w (n_out x n_in, asserted); writes rows k .. k + 8 <
                // n_in of wt at o .. o + 8 <= ldw.
                unsafe { tile8(w.as_ptr().add(o * n_in + k), n_in, wt.as_mut_ptr().add(k * ldw + o), ldw) };
            }
        }
        for o in 0..n_out {
            let k0 = if o < o8 { k8 } else { 0 };
            for k in k0..n_in {
                wt[k * ldw + o] = w[o * n_in + k];
            }
        }
        (off, ldw)
    }

    /// `dst[c * ldd + r] = src[r * lds + c]` for r, c < 8.
    ///
    /// # Safety
    /// The 8 rows of 8 floats at `src` (stride `lds`) must be readable and
    /// those at `dst` (stride `ldd`) writable.
    #[target_feature(enable = "avx2")]
    unsafe fn tile8(src: *const f32, lds: usize, dst: *mut f32, ldd: usize) {
        // SAFETY: the caller's promise.
        unsafe {
            let r: [__m256; 8] = std::array::from_fn(|i| _mm256_loadu_ps(src.add(i * lds)));
            let t0 = _mm256_unpacklo_ps(r[0], r[1]);
            let t1 = _mm256_unpackhi_ps(r[0], r[1]);
            let t2 = _mm256_unpacklo_ps(r[2], r[3]);
            let t3 = _mm256_unpackhi_ps(r[2], r[3]);
            let t4 = _mm256_unpacklo_ps(r[4], r[5]);
            let t5 = _mm256_unpackhi_ps(r[4], r[5]);
            let t6 = _mm256_unpacklo_ps(r[6], r[7]);
            let t7 = _mm256_unpackhi_ps(r[6], r[7]);
            let s0 = _mm256_shuffle_ps::<0x44>(t0, t2);
            let s1 = _mm256_shuffle_ps::<0xEE>(t0, t2);
            let s2 = _mm256_shuffle_ps::<0x44>(t1, t3);
            let s3 = _mm256_shuffle_ps::<0xEE>(t1, t3);
            let s4 = _mm256_shuffle_ps::<0x44>(t4, t6);
            let s5 = _mm256_shuffle_ps::<0xEE>(t4, t6);
            let s6 = _mm256_shuffle_ps::<0x44>(t5, t7);
            let s7 = _mm256_shuffle_ps::<0xEE>(t5, t7);
            let out = [
                _mm256_permute2f128_ps::<0x20>(s0, s4),
                _mm256_permute2f128_ps::<0x20>(s1, s5),
                _mm256_permute2f128_ps::<0x20>(s2, s6),
                _mm256_permute2f128_ps::<0x20>(s3, s7),
                _mm256_permute2f128_ps::<0x31>(s0, s4),
                _mm256_permute2f128_ps::<0x31>(s1, s5),
                _mm256_permute2f128_ps::<0x31>(s2, s6),
                _mm256_permute2f128_ps::<0x31>(s3, s7),
            ];
            for (i, v) in out.iter().enumerate() {
                _mm256_storeu_ps(dst.add(i * ldd), *v);
            }
        }
    }

    /// `y = x W^T` (then max(0, .) if `relu`) for `n` rows, any shape.
    #[target_feature(enable = "avx2,fma")]
    #[allow(clippy::too_many_arguments)]
    pub(super) fn forward_avx2(
        n: usize,
        n_in: usize,
        n_out: usize,
        x: &[f32],
        ldx: usize,
        w: &[f32],
        y: &mut [f32],
        relu: bool,
        buf: &mut Vec<f32>,
    ) {
        if n == 0 || n_out == 0 {
            return;
        }
        assert!(ldx >= n_in && x.len() >= (n - 1) * ldx + n_in);
        assert!(y.len() >= n * n_out);
        let (off, ldw) = transpose(w, n_in, n_out, buf);
        Panel { x, ldx, n_in, wt: &buf[off..off + n_in * ldw], ldw, n_out, relu }.run(n, y);
    }

    /// `y = x B` for `n` rows of `x` (`x[r * ldx + k]`, k < n_k) and `B`
    /// row-major `n_k x n_c`, any shape: the forward's microkernel on `B`
    /// copied into `buf` with its rows padded to 8 (the layer backward's
    /// `dz W`).
    #[target_feature(enable = "avx2,fma")]
    #[allow(clippy::too_many_arguments)]
    pub(super) fn times_avx2(
        n: usize,
        n_k: usize,
        n_c: usize,
        x: &[f32],
        ldx: usize,
        b: &[f32],
        y: &mut [f32],
        buf: &mut Vec<f32>,
    ) {
        if n == 0 || n_c == 0 {
            return;
        }
        assert!(ldx >= n_k && x.len() >= (n - 1) * ldx + n_k);
        assert!(y.len() >= n * n_c && b.len() >= n_k * n_c);
        let ldb = n_c.div_ceil(8) * 8;
        buf.clear();
        buf.resize(n_k * ldb, 0.0);
        for (dst, src) in buf.chunks_exact_mut(ldb).zip(b.chunks_exact(n_c)) {
            dst[..n_c].copy_from_slice(src);
        }
        Panel { x, ldx, n_in: n_k, wt: buf, ldw: ldb, n_out: n_c, relu: false }.run(n, y);
    }

    /// One layer's operands.
    struct Panel<'a> {
        x: &'a [f32],
        ldx: usize,
        n_in: usize,
        wt: &'a [f32],
        ldw: usize,
        n_out: usize,
        relu: bool,
    }

    impl Panel<'_> {
        /// All `n` rows: column blocks of up to 16 (2 vectors), 6 x 2
        /// accumulators, the classic AVX2 GEMM block.
        #[target_feature(enable = "avx2,fma")]
        fn run(&self, n: usize, y: &mut [f32]) {
            let mut c0 = 0;
            while c0 < self.n_out {
                match (self.n_out - c0).min(16).div_ceil(8) {
                    1 => self.cols::<1, 12>(n, c0, y),
                    _ => self.cols::<2, 6>(n, c0, y),
                }
                c0 += 16;
            }
        }

        /// Columns `c0 .. c0 + 8 NV` (clipped to n_out) of all `n` rows.
        #[target_feature(enable = "avx2,fma")]
        #[inline]
        fn cols<const NV: usize, const R: usize>(&self, n: usize, c0: usize, y: &mut [f32]) {
            if n >= R {
                let mut i = 0;
                while i + R <= n {
                    self.rows::<NV, R>(i, c0, y);
                    i += R;
                }
                if i < n {
                    // The last rows as one more full block overlapping the
                    // previous one (those rows are written twice, equal).
                    self.rows::<NV, R>(n - R, c0, y);
                }
            } else {
                for i in 0..n {
                    self.rows::<NV, 1>(i, c0, y);
                }
            }
        }

        /// Rows `i0 .. i0 + R`, columns `c0 .. c0 + 8 NV` (clipped).
        #[target_feature(enable = "avx2,fma")]
        #[inline]
        fn rows<const NV: usize, const R: usize>(&self, i0: usize, c0: usize, y: &mut [f32]) {
            let (ldx, ldw, n_in, n_out) = (self.ldx, self.ldw, self.n_in, self.n_out);
            // Vectors 0..NV-1 are full columns, the last has 1..=8 lanes.
            assert!(NV >= 1 && c0 + 8 * (NV - 1) < n_out && c0 + 8 * NV <= ldw);
            assert!(self.x.len() >= (i0 + R - 1) * ldx + n_in && ldx >= n_in);
            assert!(self.wt.len() >= n_in * ldw);
            assert!(y.len() >= (i0 + R) * n_out);
            let m = lane_mask(n_out - c0 - 8 * (NV - 1));
            let mut acc = [[_mm256_setzero_ps(); NV]; R];
            let xp = self.x.as_ptr();
            let wp = self.wt.as_ptr();
            for k in 0..n_in {
                let mut wv = [_mm256_setzero_ps(); NV];
                for (v, wv) in wv.iter_mut().enumerate() {
                    // SAFETY: k * ldw + c0 + 8 v + 8 <= n_in * ldw <=
                    // wt.len() (asserted: c0 + 8 NV <= ldw, k < n_in).
                    *wv = unsafe { _mm256_loadu_ps(wp.add(k * ldw + c0 + 8 * v)) };
                }
                for (r, acc) in acc.iter_mut().enumerate() {
                    // SAFETY: (i0 + r) * ldx + k < (i0 + R - 1) * ldx + n_in
                    // <= x.len() (asserted).
                    let b = _mm256_set1_ps(unsafe { *xp.add((i0 + r) * ldx + k) });
                    for v in 0..NV {
                        acc[v] = _mm256_fmadd_ps(b, wv[v], acc[v]);
                    }
                }
            }
            let zero = _mm256_setzero_ps();
            let yp = y.as_mut_ptr();
            for (r, acc) in acc.iter().enumerate() {
                for (v, &a) in acc.iter().enumerate() {
                    let a = if self.relu { _mm256_max_ps(a, zero) } else { a };
                    let o = (i0 + r) * n_out + c0 + 8 * v;
                    // SAFETY: full vectors (v < NV - 1) write o .. o + 8 <=
                    // (i0 + r) * n_out + n_out; the last writes only its
                    // mask's lanes, below n_out too (masked-off lanes are
                    // neither written nor faulted on); all < y.len()
                    // (asserted).
                    unsafe {
                        if v + 1 < NV {
                            _mm256_storeu_ps(yp.add(o), a);
                        } else {
                            _mm256_maskstore_ps(yp.add(o), m, a);
                        }
                    }
                }
            }
        }
    }
}

impl Mlp {
    /// The network of `cfg` from `n_in` inputs to `n_out` outputs:
    /// `cfg.n_hidden_layers` hidden layers of `cfg.n_neurons`.
    pub fn new(cfg: &MlpConfig, n_in: usize, n_out: usize) -> Self {
        let w = cfg.n_neurons as usize;
        let mut dims = vec![n_in];
        dims.extend(std::iter::repeat_n(w, cfg.n_hidden_layers as usize));
        dims.push(n_out);
        let mut offset = 0;
        let layers = dims
            .windows(2)
            .map(|p| {
                let l = Layer { n_in: p[0], n_out: p[1], offset };
                offset += p[0] * p[1];
                l
            })
            .collect();
        Self {
            n_in,
            n_out,
            layers,
            hidden_activation: cfg.activation,
            output_activation: cfg.output_activation,
            n_params: offset,
        }
    }

    /// Initial weights: uniform in +-sqrt(6 / (fan_in + fan_out)) (Xavier,
    /// as tiny-cuda-nn).
    pub fn init_params(&self, out: &mut [f32], rng: &mut Pcg32) {
        for l in &self.layers {
            let s = (6.0 / (l.n_in + l.n_out) as f32).sqrt();
            for p in &mut out[l.offset..l.offset + l.n_in * l.n_out] {
                *p = rng.uniform(-s, s);
            }
        }
    }

    fn act_of(&self, layer: usize) -> Activation {
        if layer + 1 == self.layers.len() { self.output_activation } else { self.hidden_activation }
    }

    /// Forward pass over `n` inputs `x[i * ldx + j]`; activations go to
    /// `s.acts`, the output is `s.output()`.
    pub fn forward(&self, params: &[f32], x: &[f32], ldx: usize, n: usize, s: &mut MlpScratch) {
        self.forward_with(Kernel::best(), params, x, ldx, n, s);
    }

    /// [`Mlp::forward`] with the given kernel (tests compare them).
    fn forward_with(&self, kernel: Kernel, params: &[f32], x: &[f32], ldx: usize, n: usize, s: &mut MlpScratch) {
        assert!(params.len() >= self.n_params);
        s.n = n;
        s.acts.resize(self.layers.len(), Vec::new());
        s.ran_bf16 = false;
        #[cfg(target_arch = "x86_64")]
        if let Some(key) = s.bf16.filter(|_| crate::mlp_amx::available() && crate::mlp_amx::supports(self)) {
            let y = s.acts.last_mut().expect("an MLP has a layer");
            y.resize(n * self.n_out, 0.0);
            crate::mlp_amx::forward(self, params, key, x, ldx, n, y, &mut s.amx);
            if self.output_activation != Activation::None {
                for v in &mut y[..n * self.n_out] {
                    *v = activate(self.output_activation, *v);
                }
            }
            s.ran_bf16 = true;
            return;
        }
        for (li, l) in self.layers.iter().enumerate() {
            let (prev, rest) = s.acts.split_at_mut(li);
            let y = &mut rest[0];
            y.resize(n * l.n_out, 0.0);
            let (inp, ld) = if li == 0 { (x, ldx) } else { (prev[li - 1].as_slice(), l.n_in) };
            let w = &params[l.offset..l.offset + l.n_in * l.n_out];
            layer_forward(kernel, n, l.n_in, l.n_out, inp, ld, w, y, self.act_of(li), &mut s.wt);
        }
    }

    /// Backward pass of the last `forward` (same `x`): `d_out` is dL/d output
    /// (`n x n_out`). Adds dL/dW into `grad` and, if `d_x` is given, writes
    /// dL/dx (`n x n_in`, row stride `n_in`).
    pub fn backward(
        &self,
        params: &[f32],
        x: &[f32],
        ldx: usize,
        d_out: &[f32],
        grad: &mut [f32],
        d_x: Option<&mut [f32]>,
        s: &mut MlpScratch,
    ) {
        self.backward_with(Kernel::best(), params, x, ldx, d_out, grad, d_x, s);
    }

    /// [`Mlp::backward`] with the given kernel (tests compare them).
    #[allow(clippy::too_many_arguments)]
    fn backward_with(
        &self,
        kernel: Kernel,
        params: &[f32],
        x: &[f32],
        ldx: usize,
        d_out: &[f32],
        grad: &mut [f32],
        d_x: Option<&mut [f32]>,
        s: &mut MlpScratch,
    ) {
        assert!(!s.ran_bf16, "MLP backward after a bfloat16 inference forward");
        let n = s.n;
        let nl = self.layers.len();
        // dz of the output layer = d_out * act'(y).
        let mut dz = std::mem::take(&mut s.grad_a);
        let mut dnext = std::mem::take(&mut s.grad_b);
        dz.clear();
        let a = self.act_of(nl - 1);
        dz.extend(d_out[..n * self.n_out].iter().zip(&s.acts[nl - 1]).map(|(d, y)| d * activation_grad(a, *y)));
        let mut d_x = d_x;
        for li in (0..nl).rev() {
            let l = self.layers[li];
            let w = &params[l.offset..l.offset + l.n_in * l.n_out];
            let (inp, ld) = if li == 0 { (x, ldx) } else { (s.acts[li - 1].as_slice(), l.n_in) };
            // dW += dz^T X
            let g = &mut grad[l.offset..l.offset + l.n_in * l.n_out];
            gemm(l.n_out, n, l.n_in, &dz, 1, l.n_out, inp, ld, 1, 1.0, g, l.n_in);
            if li == 0 {
                if let Some(dx) = d_x.take() {
                    input_grad(kernel, n, l, &dz, w, dx, &mut s.wt);
                }
                break;
            }
            // d(prev act) = dz W, then through the hidden activation.
            dnext.resize(n * l.n_in, 0.0);
            input_grad(kernel, n, l, &dz, w, &mut dnext, &mut s.wt);
            let a = self.act_of(li - 1);
            for (d, y) in dnext.iter_mut().zip(&s.acts[li - 1]) {
                *d *= activation_grad(a, *y);
            }
            std::mem::swap(&mut dz, &mut dnext);
        }
        s.grad_a = dz;
        s.grad_b = dnext;
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn check(cfg: MlpConfig, n_in: usize, n_out: usize) {
        let mlp = Mlp::new(&cfg, n_in, n_out);
        let mut rng = Pcg32::new(11, 0);
        let mut params = vec![0f32; mlp.n_params];
        mlp.init_params(&mut params, &mut rng);
        let n = 9;
        let ldx = n_in + 3; // a strided input
        let x: Vec<f32> = (0..n * ldx).map(|_| rng.uniform(-1.0, 1.0)).collect();
        let dl: Vec<f32> = (0..n * n_out).map(|_| rng.uniform(-1.0, 1.0)).collect();
        let loss = |p: &[f32], x: &[f32]| -> f64 {
            let mut s = MlpScratch::default();
            mlp.forward(p, x, ldx, n, &mut s);
            s.output().iter().zip(&dl).map(|(a, b)| *a as f64 * *b as f64).sum()
        };
        let mut s = MlpScratch::default();
        mlp.forward(&params, &x, ldx, n, &mut s);
        let mut grad = vec![0f32; mlp.n_params];
        let mut dx = vec![0f32; n * n_in];
        mlp.backward(&params, &x, ldx, &dl, &mut grad, Some(&mut dx), &mut s);
        let idx: Vec<usize> = (0..mlp.n_params).step_by(7).collect();
        crate::testutil::fd_check(|p| loss(p, &x), &params, &grad, &idx, 1e-3, 2e-3);
        let h = 1e-3f32;
        for r in 0..n {
            for j in 0..n_in {
                let mut xp = x.clone();
                xp[r * ldx + j] += h;
                let up = loss(&params, &xp);
                xp[r * ldx + j] -= 2.0 * h;
                let fd = (up - loss(&params, &xp)) / (2.0 * h as f64);
                let g = dx[r * n_in + j] as f64;
                assert!((fd - g).abs() < 2e-3 * (1.0 + fd.abs()), "{cfg:?} x[{r},{j}]: {fd} vs {g}");
            }
        }
    }

    #[test]
    fn mlp_backward_matches_finite_differences() {
        for out_act in
            [Activation::None, Activation::Sigmoid, Activation::Exponential, Activation::Softplus, Activation::ReLU]
        {
            check(
                MlpConfig {
                    n_neurons: 16,
                    n_hidden_layers: 2,
                    activation: Activation::ReLU,
                    output_activation: out_act,
                },
                5,
                3,
            );
        }
        check(
            MlpConfig {
                n_neurons: 32,
                n_hidden_layers: 0,
                activation: Activation::ReLU,
                output_activation: Activation::None,
            },
            4,
            2,
        );
        check(MlpConfig { n_neurons: 64, n_hidden_layers: 1, ..Default::default() }, 32, 16);
    }

    #[test]
    fn forward_is_the_matrix_product() {
        let cfg = MlpConfig { n_neurons: 16, n_hidden_layers: 0, ..Default::default() };
        let mlp = Mlp::new(&cfg, 2, 2);
        let params = [1.0, 2.0, 3.0, -4.0]; // W = [[1,2],[3,-4]]
        let mut s = MlpScratch::default();
        mlp.forward(&params, &[1.0, 1.0, 0.5, -1.0], 2, 2, &mut s);
        assert_eq!(s.output(), &[3.0, -1.0, -1.5, 5.5]);
    }

    /// The SIMD kernel against the matrixmultiply path: random weights and
    /// inputs, row counts around the kernels' row blocks, strided input,
    /// every activation (hidden and output), widths below, at and past 64.
    #[test]
    fn simd_forward_matches_gemm() {
        let kernels: Vec<Kernel> = [Kernel::Avx512, Kernel::Avx2].into_iter().filter(|k| k.available()).collect();
        #[cfg(target_arch = "x86_64")]
        if !crate::simd_disabled() {
            let want = if std::is_x86_feature_detected!("avx512f") { Kernel::Avx512 } else { Kernel::Avx2 };
            if want.available() {
                assert_eq!(Kernel::best(), want);
            }
        }
        if crate::simd_disabled() {
            assert_eq!(Kernel::best(), Kernel::Gemm);
        }
        if kernels.is_empty() {
            eprintln!("simd_forward_matches_gemm: no SIMD kernel on this CPU, nothing to compare");
        }
        let acts =
            [Activation::None, Activation::ReLU, Activation::Sigmoid, Activation::Exponential, Activation::Softplus];
        let mut rng = Pcg32::new(5, 1);
        let mut cases = 0;
        for &kernel in &kernels {
            for n_in in [1, 3, 16, 31, 32, 64] {
                for n_out in [1, 3, 16, 17, 64, 80, 130] {
                    for (hidden, width) in [(0u32, 64u32), (1, 64), (2, 16), (1, 33)] {
                        for (ai, &act) in acts.iter().enumerate() {
                            let out_act = acts[(ai + n_out + hidden as usize) % acts.len()];
                            let cfg = MlpConfig {
                                n_neurons: width,
                                n_hidden_layers: hidden,
                                activation: act,
                                output_activation: out_act,
                            };
                            let mlp = Mlp::new(&cfg, n_in, n_out);
                            let mut params = vec![0f32; mlp.n_params];
                            mlp.init_params(&mut params, &mut rng);
                            let n = [0, 1, 5, 6, 7, 13, 16, 17, 100, 257][cases % 10];
                            let ldx = if cases % 3 == 0 { n_in } else { n_in + 1 + cases % 5 };
                            let x: Vec<f32> = (0..n * ldx).map(|_| rng.uniform(-2.0, 2.0)).collect();
                            let (mut a, mut b) = (MlpScratch::default(), MlpScratch::default());
                            mlp.forward_with(Kernel::Gemm, &params, &x, ldx, n, &mut a);
                            mlp.forward_with(kernel, &params, &x, ldx, n, &mut b);
                            assert_eq!(a.acts.len(), b.acts.len());
                            for (li, (ya, yb)) in a.acts.iter().zip(&b.acts).enumerate() {
                                assert_eq!(ya.len(), yb.len());
                                for (i, (p, q)) in ya.iter().zip(yb).enumerate() {
                                    // Stacked exponentials overflow: equal infinities
                                    // (and the NaNs of inf * 0) agree too.
                                    let same = p == q || (p.is_nan() && q.is_nan());
                                    assert!(
                                        same || (p - q).abs() <= 1e-5 * (1.0 + p.abs()),
                                        "{kernel:?} {cfg:?} {n_in}->{n_out} n={n} ldx={ldx} layer {li} [{i}]: {p} vs {q}"
                                    );
                                }
                            }
                            cases += 1;
                        }
                    }
                }
            }
        }
        eprintln!("simd_forward_matches_gemm: {cases} cases over {kernels:?}");
    }

    /// The backward on every SIMD kernel against the matrixmultiply path:
    /// weight gradients (added to a gradient that holds values) and dL/dx,
    /// for widths around the 8-wide vectors, strided input, every hidden
    /// activation.
    #[test]
    fn simd_backward_matches_gemm() {
        let kernels: Vec<Kernel> = [Kernel::Avx512, Kernel::Avx2].into_iter().filter(|k| k.available()).collect();
        let acts = [Activation::ReLU, Activation::Sigmoid, Activation::Softplus];
        let mut rng = Pcg32::new(6, 2);
        let close = |p: f32, q: f32| (p - q).abs() <= 1e-5 * (1.0 + p.abs());
        for &kernel in &kernels {
            for (k, (n_in, width, n_out)) in
                [(1, 16, 1), (3, 17, 3), (31, 64, 3), (32, 64, 16), (9, 33, 64), (64, 64, 130)].into_iter().enumerate()
            {
                let cfg =
                    MlpConfig { n_neurons: width, n_hidden_layers: 2, activation: acts[k % 3], ..Default::default() };
                let mlp = Mlp::new(&cfg, n_in, n_out);
                let mut params = vec![0f32; mlp.n_params];
                mlp.init_params(&mut params, &mut rng);
                let n = [1, 7, 256][k % 3];
                let ldx = n_in + k % 2;
                let x: Vec<f32> = (0..n * ldx).map(|_| rng.uniform(-2.0, 2.0)).collect();
                let d: Vec<f32> = (0..n * n_out).map(|_| rng.uniform(-1.0, 1.0)).collect();
                let g0: Vec<f32> = (0..mlp.n_params).map(|_| rng.uniform(-1.0, 1.0)).collect();
                let run = |kern: Kernel| {
                    let mut s = MlpScratch::default();
                    let (mut g, mut dx) = (g0.clone(), vec![0f32; n * n_in]);
                    mlp.forward_with(kern, &params, &x, ldx, n, &mut s);
                    mlp.backward_with(kern, &params, &x, ldx, &d, &mut g, Some(&mut dx), &mut s);
                    (g, dx)
                };
                let (want, got) = (run(Kernel::Gemm), run(kernel));
                for (i, (p, q)) in want.0.iter().zip(&got.0).enumerate() {
                    assert!(close(*p, *q), "{kernel:?} {n_in}->{width}->{n_out} n={n}: dW[{i}] {p} vs {q}");
                }
                for (i, (p, q)) in want.1.iter().zip(&got.1).enumerate() {
                    assert!(close(*p, *q), "{kernel:?} {n_in}->{width}->{n_out} n={n}: dx[{i}] {p} vs {q}");
                }
            }
        }
    }

    /// The AVX2 forward's transposed weights, its 8 x 8 tiles and edges,
    /// are W^T exactly, zero padded, for every shape around the tiles.
    #[cfg(target_arch = "x86_64")]
    #[test]
    fn avx2_transpose_is_exact() {
        if !std::is_x86_feature_detected!("avx2") {
            eprintln!("avx2_transpose_is_exact: no AVX2 on this CPU");
            return;
        }
        let mut buf = Vec::new();
        for n_in in 1..=25 {
            for n_out in 1..=25 {
                let w: Vec<f32> = (0..n_in * n_out).map(|i| i as f32 + 0.5).collect();
                // SAFETY: AVX2 is present (checked above).
                let (off, ldw) = unsafe { super::x86_avx2::transpose(&w, n_in, n_out, &mut buf) };
                assert_eq!(ldw, n_out.div_ceil(8) * 8);
                let wt = &buf[off..off + n_in * ldw];
                for k in 0..n_in {
                    for o in 0..ldw {
                        let want = if o < n_out { w[o * n_in + k] } else { 0.0 };
                        assert_eq!(wt[k * ldw + o], want, "{n_in} x {n_out}: [{k}][{o}]");
                    }
                }
            }
        }
    }

    /// The AVX2 kernel is the AVX-512 one's twin: the same FMA chains, so
    /// equal bit for bit (where the CPU has both).
    #[test]
    fn avx2_forward_equals_avx512_bit_for_bit() {
        if !(Kernel::Avx512.available() && Kernel::Avx2.available()) {
            eprintln!("avx2_forward_equals_avx512_bit_for_bit: this CPU lacks one of them");
            return;
        }
        let mut rng = Pcg32::new(9, 3);
        for (n_in, n_out, n) in [(32, 64, 257), (64, 64, 100), (64, 16, 7), (31, 3, 13), (64, 130, 6)] {
            let cfg = MlpConfig { n_neurons: 64, n_hidden_layers: 1, ..Default::default() };
            let mlp = Mlp::new(&cfg, n_in, n_out);
            let mut params = vec![0f32; mlp.n_params];
            mlp.init_params(&mut params, &mut rng);
            let x: Vec<f32> = (0..n * n_in).map(|_| rng.uniform(-2.0, 2.0)).collect();
            let (mut a, mut b) = (MlpScratch::default(), MlpScratch::default());
            mlp.forward_with(Kernel::Avx512, &params, &x, n_in, n, &mut a);
            mlp.forward_with(Kernel::Avx2, &params, &x, n_in, n, &mut b);
            let bits = |s: &MlpScratch| s.acts.iter().flatten().map(|v| v.to_bits()).collect::<Vec<_>>();
            assert_eq!(bits(&a), bits(&b), "{n_in}->{n_out}, {n} rows");
        }
    }
}
