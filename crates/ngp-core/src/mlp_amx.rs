//! Inference of a whole [`Mlp`] on Intel AMX tiles in bfloat16 (x86-64
//! CPUs with AMX-BF16, e.g. Sapphire Rapids): the interactive render's
//! fast path, not training's. Weights and activations are rounded to
//! bfloat16 (8-bit mantissa), products accumulate in f32.
//!
//! Per block of 16 samples: the inputs are rounded into a 16 x 64 bf16
//! staging block (`A`, up to two 16 x 32 tiles), each layer's outputs (up
//! to four 16 x 16 f32 tiles `C`) are accumulated by `tdpbf16ps` against
//! the layer's weights (`B` tiles, packed once per call in the pair-
//! interleaved layout AMX wants), then either turned (ReLU, bf16) into the
//! next layer's `A` or, for the last layer, written out in f32. Nothing of
//! the hidden layers is kept (inference only). Layers wider than 64 in or
//! out are not handled (`supports` says so; callers use the f32 kernels).
//!
//! Tile registers: tmm0..3 the C tiles, tmm4..5 the A tiles, tmm6 the B
//! tile being used.

use std::arch::asm;
use std::arch::x86_64::*;
use std::sync::OnceLock;

use crate::config::Activation;
use crate::mlp::Mlp;

/// Widest layer input and output the kernel handles.
const MAX_WIDTH: usize = 64;
/// Rows per tile: samples per block.
const ROWS: usize = 16;

/// Whether this CPU runs AMX-BF16 with every feature the kernels enable
/// (AVX-512 F, BW and BF16) and the OS lets this process use tile data
/// (asked once, Linux only: [`tile_permission`]); `NGP_NO_AMX=1` (or
/// `NGP_NO_SIMD=1`) in the environment says no (the f32 kernels run).
pub fn available() -> bool {
    static OK: OnceLock<bool> = OnceLock::new();
    *OK.get_or_init(|| {
        if crate::simd_disabled() || std::env::var_os("NGP_NO_AMX").is_some_and(|v| v == "1") {
            return false;
        }
        // CPUID.(7, 0).EDX: bit 22 AMX-BF16, bit 24 AMX-TILE.
        let l7 = __cpuid_count(7, 0);
        let amx = l7.edx & (1 << 22) != 0 && l7.edx & (1 << 24) != 0;
        // The `#[target_feature]`s of the kernels below, each checked.
        let avx512 = std::is_x86_feature_detected!("avx512f")
            && std::is_x86_feature_detected!("avx512bw")
            && std::is_x86_feature_detected!("avx512bf16");
        amx && avx512 && tile_permission()
    })
}

/// Asks Linux for this process's permission to use the AMX tile data
/// (`arch_prctl(ARCH_REQ_XCOMP_PERM, XFEATURE_XTILEDATA)` through libc).
#[cfg(target_os = "linux")]
fn tile_permission() -> bool {
    const ARCH_REQ_XCOMP_PERM: libc::c_long = 0x1023;
    const XFEATURE_XTILEDATA: libc::c_long = 18;
    // SAFETY: arch_prctl with these arguments only changes this process's
    // permission to use the tile state; it reads no memory of ours.
    unsafe { libc::syscall(libc::SYS_arch_prctl, ARCH_REQ_XCOMP_PERM, XFEATURE_XTILEDATA) == 0 }
}

/// Other systems (Windows, macOS): no AMX path (their ways of granting
/// tile state are not implemented); the f32 kernels run.
#[cfg(not(target_os = "linux"))]
fn tile_permission() -> bool {
    false
}

/// Whether the kernel handles `mlp`'s shape (every layer at most 64 wide,
/// hidden layers ReLU).
pub fn supports(mlp: &Mlp) -> bool {
    let relu_hidden = mlp.layers.len() < 2 || mlp.hidden_activation == Activation::ReLU;
    relu_hidden && mlp.layers.iter().all(|l| l.n_in <= MAX_WIDTH && l.n_out <= MAX_WIDTH)
}

/// Scratch of the kernel: the packed weights (kept while the caller's key
/// and the network's shape stay the same: a render calls it per wave of a
/// few hundred samples) and one block's staging.
#[derive(Default, Clone)]
pub struct AmxScratch {
    buf: Vec<u16>,
    /// The key and layers `buf` was packed for (None: nothing packed).
    key: Option<u64>,
    layers: Vec<crate::mlp::Layer>,
    /// Where each layer's tiles start in `buf` (words).
    tile_at: Vec<usize>,
}

/// Tiles of a layer: K blocks (of 32 inputs) and N blocks (of 16 outputs).
fn blocks(n_in: usize, n_out: usize) -> (usize, usize) {
    (n_in.div_ceil(32), n_out.div_ceil(ROWS))
}

/// u16 words of one packed B tile (16 pair-rows x 16 columns x 2).
const TILE_WORDS: usize = 512;

/// `out[n x n_out] = mlp(x)` before the output activation (the caller
/// applies it), for `n` inputs `x[i * ldx + j]`. Needs [`available`] and
/// [`supports`]. The weights are packed again unless `key` is that of the
/// last call with `s` (the caller's promise: same key, same weights).
#[allow(clippy::too_many_arguments)]
pub fn forward(
    mlp: &Mlp,
    params: &[f32],
    key: u64,
    x: &[f32],
    ldx: usize,
    n: usize,
    out: &mut [f32],
    s: &mut AmxScratch,
) {
    assert!(available() && supports(mlp), "AMX forward without AMX or for an unsupported shape");
    assert!(params.len() >= mlp.n_params && ldx >= mlp.n_in && out.len() >= n * mlp.n_out);
    if n == 0 {
        return;
    }
    assert!(x.len() >= (n - 1) * ldx + mlp.n_in);
    // SAFETY: AMX-BF16, AVX512-BF16 and AVX-512F are present and tile data
    // is permitted (`available`); the shapes are within the kernel's limits
    // (`supports`) and the slices' bounds are asserted above.
    unsafe { forward_amx(mlp, params, key, x, ldx, n, out, s) }
}

#[target_feature(enable = "avx512f,avx512bw,avx512bf16")]
#[allow(clippy::too_many_arguments)]
fn forward_amx(
    mlp: &Mlp,
    params: &[f32],
    key: u64,
    x: &[f32],
    ldx: usize,
    n: usize,
    out: &mut [f32],
    s: &mut AmxScratch,
) {
    // Layout of the scratch (u16 words, from a 64-byte boundary): the
    // packed tiles of every layer, then the A staging (16 rows x 64 bf16),
    // then the C staging (16 rows x 64 f32).
    s.tile_at.clear();
    let mut words = 0;
    for l in &mlp.layers {
        let (kb, nb) = blocks(l.n_in, l.n_out);
        s.tile_at.push(words);
        words += kb * nb * TILE_WORDS;
    }
    let tile_at = &s.tile_at;
    let a_at = words;
    let c_at = a_at + ROWS * MAX_WIDTH;
    let total = c_at + 2 * ROWS * MAX_WIDTH + 32;
    let packed = s.key == Some(key) && s.layers == mlp.layers && s.buf.len() == total;
    if !packed {
        s.buf.clear();
        s.buf.resize(total, 0);
    }
    // The buffer is not reallocated while packed: the same aligned start.
    let base = s.buf.as_ptr().align_offset(64).min(32);
    let buf = &mut s.buf[base..base + total - 32];
    if !packed {
        pack(mlp, params, tile_at, buf);
        s.key = Some(key);
        s.layers.clone_from(&mlp.layers);
    }
    let cfg = TileConfig::new();
    let p = buf.as_mut_ptr();
    // SAFETY: the configuration is a valid palette-1 layout; every tile
    // load and store below reads or writes 16 rows of 64 bytes at the
    // given stride inside `buf` (the offsets computed above, all within
    // `total - 32` words), or of the C staging.
    unsafe {
        asm!("ldtilecfg [{}]", in(reg) cfg.0.as_ptr(), options(nostack, readonly));
        let a = p.add(a_at);
        let c = p.add(c_at) as *mut f32;
        let last = mlp.layers.len() - 1;
        for i0 in (0..n).step_by(ROWS) {
            let rows = (n - i0).min(ROWS);
            // The block's inputs into A (zero rows past n).
            to_bf16_rows(x.as_ptr().add(i0 * ldx), ldx, rows, mlp.n_in, false, a);
            for (li, l) in mlp.layers.iter().enumerate() {
                let (kb, nb) = blocks(l.n_in, l.n_out);
                load_a(a, kb);
                let tiles = p.add(tile_at[li]);
                for j in 0..nb {
                    for k in 0..kb {
                        let b = tiles.add((k * nb + j) * TILE_WORDS);
                        dot(j, k, b);
                    }
                }
                store_c(c, nb);
                if li < last {
                    // ReLU, then bf16 into the next layer's A.
                    to_bf16_rows(c, MAX_WIDTH, ROWS, l.n_out, true, a);
                } else {
                    for r in 0..rows {
                        std::ptr::copy_nonoverlapping(
                            c.add(r * MAX_WIDTH),
                            out.as_mut_ptr().add((i0 + r) * l.n_out),
                            l.n_out,
                        );
                    }
                }
            }
        }
        asm!("tilerelease", options(nostack, nomem));
    }
}

/// Packs every layer's weights into B tiles at `tile_at` of `buf`: tile
/// (k, j) of a layer holds W[o][i] (o = 16 j + c, i = 32 k + 2 r + e) at
/// word 2 (16 r + c) + e, zero beyond the layer.
fn pack(mlp: &Mlp, params: &[f32], tile_at: &[usize], buf: &mut [u16]) {
    for (l, &at) in mlp.layers.iter().zip(tile_at) {
        let (kb, nb) = blocks(l.n_in, l.n_out);
        let w = &params[l.offset..l.offset + l.n_in * l.n_out];
        for k in 0..kb {
            for j in 0..nb {
                let t = &mut buf[at + (k * nb + j) * TILE_WORDS..][..TILE_WORDS];
                for r in 0..16 {
                    for c in 0..16 {
                        for e in 0..2 {
                            let (o, i) = (16 * j + c, 32 * k + 2 * r + e);
                            let v = if o < l.n_out && i < l.n_in { w[o * l.n_in + i] } else { 0.0 };
                            t[2 * (16 * r + c) + e] = to_bf16(v);
                        }
                    }
                }
            }
        }
    }
}

/// Palette 1, every tile 16 rows of 64 bytes.
#[repr(C, align(64))]
struct TileConfig([u8; 64]);

impl TileConfig {
    fn new() -> Self {
        let mut c = [0u8; 64];
        c[0] = 1;
        for t in 0..8 {
            c[16 + 2 * t] = 64;
            c[48 + t] = ROWS as u8;
        }
        Self(c)
    }
}

/// Round to nearest even, as `vcvtne2ps2bf16` (finite values).
fn to_bf16(v: f32) -> u16 {
    let b = v.to_bits();
    ((b + 0x7fff + ((b >> 16) & 1)) >> 16) as u16
}

/// The first `rows` rows (stride `ld` floats) of `n` columns (at most 64)
/// into the A staging (16 rows of 64 bf16), with max(0, .) if `relu`:
/// columns up to the next multiple of 32 are written (zero past `n`),
/// rows past `rows` are zero.
#[target_feature(enable = "avx512f,avx512bw,avx512bf16")]
#[inline]
unsafe fn to_bf16_rows(src: *const f32, ld: usize, rows: usize, n: usize, relu: bool, a: *mut u16) {
    let keep = |c0: usize| -> __mmask16 {
        let k = n.saturating_sub(c0).min(16);
        if k == 16 { 0xffff } else { ((1u32 << k) - 1) as __mmask16 }
    };
    let halves = n.div_ceil(32);
    let z = _mm512_setzero_ps();
    for h in 0..halves {
        let o = 32 * h;
        let (m_lo, m_hi) = (keep(o), keep(o + 16));
        for r in 0..ROWS {
            // SAFETY (caller): rows below `rows` hold `n` floats at `src +
            // r ld` (masked lanes are not read); A holds 16 rows of 64.
            unsafe {
                let v = if r < rows {
                    let p = src.add(r * ld + o);
                    let (mut lo, mut hi) = (_mm512_maskz_loadu_ps(m_lo, p), _mm512_maskz_loadu_ps(m_hi, p.add(16)));
                    if relu {
                        lo = _mm512_max_ps(lo, z);
                        hi = _mm512_max_ps(hi, z);
                    }
                    // 32 bf16 words reinterpreted as 512 bits.
                    std::mem::transmute::<__m512bh, __m512i>(_mm512_cvtne2ps_pbh(hi, lo))
                } else {
                    _mm512_setzero_si512()
                };
                _mm512_storeu_si512(a.add(r * MAX_WIDTH + o) as *mut _, v);
            }
        }
    }
}

/// Loads A tile k (columns 32 k ..) of the staging block into tmm4 + k.
#[inline(always)]
unsafe fn load_a(a: *const u16, kb: usize) {
    let stride = 2 * MAX_WIDTH;
    unsafe {
        asm!("tileloadd tmm4, [{p} + {s}]", p = in(reg) a, s = in(reg) stride, options(nostack, readonly));
        if kb > 1 {
            asm!("tileloadd tmm5, [{p} + {s}]", p = in(reg) a.add(32), s = in(reg) stride, options(nostack, readonly));
        }
    }
}

/// C tile j += A tile k x the B tile at `b` (zeroing C first for k = 0).
#[inline(always)]
unsafe fn dot(j: usize, k: usize, b: *const u16) {
    macro_rules! dp {
        ($c:literal, $a:literal) => {
            asm!(
                concat!("tileloadd tmm6, [{p} + {s}]\n", "tdpbf16ps tmm", $c, ", tmm", $a, ", tmm6"),
                p = in(reg) b, s = in(reg) 64usize, options(nostack, readonly)
            )
        };
    }
    macro_rules! zero {
        ($c:literal) => {
            asm!(concat!("tilezero tmm", $c), options(nostack, nomem))
        };
    }
    unsafe {
        match (j, k) {
            (0, 0) => {
                zero!("0");
                dp!("0", "4")
            }
            (0, _) => dp!("0", "5"),
            (1, 0) => {
                zero!("1");
                dp!("1", "4")
            }
            (1, _) => dp!("1", "5"),
            (2, 0) => {
                zero!("2");
                dp!("2", "4")
            }
            (2, _) => dp!("2", "5"),
            (3, 0) => {
                zero!("3");
                dp!("3", "4")
            }
            _ => dp!("3", "5"),
        }
    }
}

/// Stores C tiles 0 .. nb into the C staging (16 rows x 64 f32).
#[inline(always)]
unsafe fn store_c(c: *mut f32, nb: usize) {
    let stride = 4 * MAX_WIDTH;
    macro_rules! st {
        ($t:literal, $off:expr) => {
            asm!(concat!("tilestored [{p} + {s}], tmm", $t), p = in(reg) c.add($off), s = in(reg) stride, options(nostack))
        };
    }
    unsafe {
        st!("0", 0);
        if nb > 1 {
            st!("1", 16);
        }
        if nb > 2 {
            st!("2", 32);
        }
        if nb > 3 {
            st!("3", 48);
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::config::MlpConfig;
    use crate::mlp::MlpScratch;
    use crate::rng::Pcg32;

    fn check(n_in: usize, hidden: u32, layers: u32, n_out: usize, n: usize) {
        let cfg = MlpConfig { n_neurons: hidden, n_hidden_layers: layers, ..Default::default() };
        let mlp = Mlp::new(&cfg, n_in, n_out);
        let mut rng = Pcg32::new(7, 1);
        let mut params = vec![0f32; mlp.n_params];
        mlp.init_params(&mut params, &mut rng);
        let ldx = n_in + 3;
        let x: Vec<f32> = (0..n * ldx).map(|_| rng.uniform(-1.0, 1.0)).collect();
        let mut s = MlpScratch::default();
        mlp.forward(&params, &x, ldx, n, &mut s);
        let mut want = s.output().to_vec();
        // Before the output activation.
        if mlp.output_activation != Activation::None {
            let mut s0 = MlpScratch::default();
            let lin = Mlp { output_activation: Activation::None, ..mlp.clone() };
            lin.forward(&params, &x, ldx, n, &mut s0);
            want = s0.output().to_vec();
        }
        let mut got = vec![f32::NAN; n * n_out];
        let mut s = AmxScratch::default();
        forward(&mlp, &params, 1, &x, ldx, n, &mut got, &mut s);
        let close = |got: &[f32], want: &[f32]| {
            let scale = want.iter().map(|v| v.abs()).fold(0.0f32, f32::max).max(1e-3);
            for (i, (g, w)) in got.iter().zip(want).enumerate() {
                assert!(
                    (g - w).abs() <= 0.02 * scale,
                    "{n_in}-{hidden}x{layers}-{n_out}, n {n}: output {i}: {g} vs {w}"
                );
            }
        };
        close(&got, &want);
        // New weights under a new key are packed again.
        for p in &mut params {
            *p *= -0.7;
        }
        let lin = Mlp { output_activation: Activation::None, ..mlp.clone() };
        let mut s0 = MlpScratch::default();
        lin.forward(&params, &x, ldx, n, &mut s0);
        forward(&mlp, &params, 2, &x, ldx, n, &mut got, &mut s);
        close(&got, s0.output());
    }

    #[test]
    fn amx_forward_matches_the_f32_forward() {
        if !available() {
            eprintln!("no AMX-BF16 here: skipped");
            return;
        }
        check(32, 64, 1, 16, 1000);
        check(32, 64, 2, 3, 37);
        check(5, 64, 2, 3, 16);
        check(19, 48, 3, 64, 3);
        check(64, 64, 1, 1, 17);
        assert!(!supports(&Mlp::new(&MlpConfig { n_neurons: 128, ..Default::default() }, 32, 3)));
    }

    #[test]
    fn bf16_rounding_is_to_nearest_even() {
        assert_eq!(to_bf16(1.0), 0x3f80);
        assert_eq!(to_bf16(f32::from_bits(0x3f80_8000)), 0x3f80);
        assert_eq!(to_bf16(f32::from_bits(0x3f81_8000)), 0x3f82);
        assert_eq!(to_bf16(f32::from_bits(0x3f80_8001)), 0x3f81);
        if available() {
            let x: Vec<f32> =
                (0..40).map(|i| (i as f32 * 0.37 - 5.0).exp() * if i % 3 == 0 { -1.0 } else { 1.0 }).collect();
            let mut a = [7u16; ROWS * MAX_WIDTH];
            // SAFETY: AVX512-BF16 is present; x holds one row of 40 floats, a 16 rows of 64.
            unsafe { to_bf16_rows(x.as_ptr(), 40, 1, 40, false, a.as_mut_ptr()) };
            for (i, &v) in a.iter().enumerate() {
                let want = if i < 40 { to_bf16(x[i]) } else { 0 };
                assert_eq!(v, want, "word {i}");
            }
        }
    }
}
