//! Configuration: serde structs whose `Default`s are the numbers of the
//! seeds and instant-ngp, and a reader for tiny-cuda-nn style JSON presets
//! (`{"encoding": {"otype": "HashGrid", ...}, "network": {...}, ...}`).

use serde::{Deserialize, Serialize};
use serde_json::{Map, Value};
use std::path::Path;

use crate::error::{NgpError, Result};

/// The largest resolution of a grid level, 2^21 (8x instant-ngp's finest,
/// 2048 x aabb_scale 128): a 3D level's count of cells, resolution^3, must
/// fit in a u64.
pub const MAX_RESOLUTION: u32 = 1 << 21;

/// Multiresolution hash encoding.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct HashGridConfig {
    /// L: number of levels.
    pub n_levels: u32,
    /// F: features per level.
    pub n_features_per_level: u32,
    /// log2 of T, the maximum number of entries per level.
    pub log2_hashmap_size: u32,
    /// N_min: the coarsest resolution.
    pub base_resolution: u32,
    /// b: the growth factor between levels.
    pub per_level_scale: f32,
    /// `false` turns hashing off: every level is a dense grid (the seed's
    /// baseline C); memory grows as the sum of N_l^d * F.
    #[serde(default = "yes")]
    pub hashed: bool,
    /// How each level's lattice is cut into cells: the cubic grid's 2^d
    /// corners (instant-ngp) or the simplex lattice's d + 1 vertices (seed
    /// 000, section 6). Older snapshots have the cubic grid.
    #[serde(default)]
    pub lattice: Lattice,
}

fn yes() -> bool {
    true
}

/// The cells of a grid level: what a point interpolates.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Serialize, Deserialize)]
pub enum Lattice {
    /// The cubic grid: a point interpolates the 2^d corners of its cell
    /// d-linearly (instant-ngp, tiny-cuda-nn).
    #[default]
    Cubic,
    /// The simplex lattice (Wen and Yang 2023): the point is skewed into
    /// the lattice of simplex noise and interpolates the d + 1 vertices of
    /// its simplex with barycentric weights (see [`crate::grid`]).
    Simplex,
}

impl Lattice {
    /// Vertices a point interpolates in `dims` dimensions: 2^d or d + 1.
    pub fn corners(self, dims: usize) -> usize {
        match self {
            Lattice::Cubic => 1 << dims,
            Lattice::Simplex => dims + 1,
        }
    }
}

impl Default for HashGridConfig {
    fn default() -> Self {
        Self::nerf(1.0)
    }
}

impl HashGridConfig {
    /// instant-ngp's NeRF grid: L=16, F=2, T=2^19, N_min=16, N_max=2048*aabb_scale.
    pub fn nerf(aabb_scale: f32) -> Self {
        Self::with_max_resolution(16, 2, 19, 16, 2048.0 * aabb_scale)
    }

    /// A grid whose finest level has resolution `n_max`:
    /// b = exp((ln N_max - ln N_min) / (L - 1)).
    pub fn with_max_resolution(levels: u32, features: u32, log2_t: u32, n_min: u32, n_max: f32) -> Self {
        let per_level_scale =
            if levels > 1 { ((n_max.ln() - (n_min as f32).ln()) / (levels - 1) as f32).exp() } else { 1.0 };
        Self {
            n_levels: levels,
            n_features_per_level: features,
            log2_hashmap_size: log2_t,
            base_resolution: n_min,
            per_level_scale,
            hashed: true,
            lattice: Lattice::Cubic,
        }
    }

    /// The finest level's resolution N_max = N_min * b^(L - 1).
    pub fn max_resolution(&self) -> f32 {
        self.base_resolution as f32 * self.per_level_scale.powi(self.n_levels as i32 - 1)
    }

    /// The same grid with `levels` levels of `features` features each: the
    /// table size, the coarsest and the finest resolutions are kept (the
    /// per-level scale follows), as are hashing and the lattice. instant-ngp's
    /// NeRF presets trade levels for features this way (16 x 2, 8 x 4, 6 x 8).
    pub fn with_levels(&self, levels: u32, features: u32) -> Self {
        Self {
            hashed: self.hashed,
            lattice: self.lattice,
            ..Self::with_max_resolution(
                levels,
                features,
                self.log2_hashmap_size,
                self.base_resolution,
                self.max_resolution(),
            )
        }
    }

    /// Width of the encoding's output: `n_levels * n_features_per_level`
    /// features per point (32 for instant-ngp's grid).
    pub fn n_output_dims(&self) -> usize {
        (self.n_levels * self.n_features_per_level) as usize
    }

    /// Refuses grids too large to train: a dense grid (`hashed: false`)
    /// grows as the sum of N_l^d * F. The limit is 2^31 parameters (8 GiB
    /// of f32, 32 GiB with gradients and Adam's moments).
    pub fn check_size(&self, dims: usize) -> Result<()> {
        // The count in f64 first: the exact u64 count overflows for a grid
        // far past the limit (a fine dense grid, or 32 levels of scale 2).
        let t = 2f64.powi(self.log2_hashmap_size as i32);
        let (mut estimate, mut largest_level) = (0f64, 0f64);
        for l in 0..self.n_levels {
            let scale = crate::grid::level_scale(self, l);
            let dense = crate::grid::lattice_resolution(self.lattice, scale, dims).powi(dims as i32);
            largest_level = largest_level.max(dense);
            let entries = if self.hashed && dense > t { t } else { dense };
            estimate += entries * self.n_features_per_level as f64;
        }
        let n = if estimate < 2f64.powi(40) && largest_level < 2f64.powi(62) {
            crate::grid::GridGeometry::count_params(self, dims) as f64
        } else {
            estimate
        };
        if n.is_nan() || n >= (1u64 << 31) as f64 {
            let gib = n * 4.0 / (1u64 << 30) as f64;
            let finest = self.base_resolution as f32 * self.per_level_scale.powi(self.n_levels as i32 - 1);
            return Err(NgpError::InvalidConfig(format!(
                "the {} grid has {n:.0} parameters ({gib:.1} GiB of f32, about 4x that with gradients and Adam \
                 state) at a finest resolution of {finest:.0}; lower the finest resolution (--max-resolution) {}",
                if self.hashed { "hash" } else { "dense" },
                if self.hashed { "or log2_hashmap_size" } else { "or use the hash grid" }
            )));
        }
        Ok(())
    }

    /// Checks each field against what the grid supports: 1..=32 levels, 1, 2, 4
    /// or 8 features per level, `log2_hashmap_size` in 4..=26, a base resolution
    /// of at least 2, a per-level scale in [1, 4] and a finest resolution of at
    /// most [`MAX_RESOLUTION`]. The size check is [`check_size`](Self::check_size).
    pub fn validate(&self) -> Result<()> {
        let bad = |m: String| Err(NgpError::InvalidConfig(m));
        if !(1..=32).contains(&self.n_levels) {
            return bad(format!("encoding.n_levels must be in 1..=32, got {}", self.n_levels));
        }
        if ![1, 2, 4, 8].contains(&self.n_features_per_level) {
            return bad(format!(
                "encoding.n_features_per_level must be 1, 2, 4 or 8, got {}",
                self.n_features_per_level
            ));
        }
        if !(4..=26).contains(&self.log2_hashmap_size) {
            return bad(format!("encoding.log2_hashmap_size must be in 4..=26, got {}", self.log2_hashmap_size));
        }
        if self.base_resolution < 2 {
            return bad(format!("encoding.base_resolution must be >= 2, got {}", self.base_resolution));
        }
        if !(self.per_level_scale.is_finite() && self.per_level_scale >= 1.0 && self.per_level_scale <= 4.0) {
            return bad(format!("encoding.per_level_scale must be in [1, 4], got {}", self.per_level_scale));
        }
        // The finest level's resolution, as the grid computes it.
        let l = self.n_levels - 1;
        let finest = (l as f32 * self.per_level_scale.log2()).exp2() * self.base_resolution as f32;
        if finest.is_nan() || finest > MAX_RESOLUTION as f32 {
            return bad(format!(
                "the finest resolution, encoding.base_resolution x per_level_scale^(n_levels - 1) = {} x {}^{l} = \
                 {finest:.0}, must be at most {MAX_RESOLUTION}",
                self.base_resolution, self.per_level_scale
            ));
        }
        Ok(())
    }
}

/// Activation functions.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
pub enum Activation {
    /// Identity (tiny-cuda-nn's `None`, also read as `Linear`).
    None,
    /// `max(x, 0)`.
    ReLU,
    /// `1 / (1 + e^-x)`, in (0, 1).
    Sigmoid,
    /// `e^x` (NeRF densities).
    Exponential,
    /// `ln(1 + e^x)` (the identity above x = 15).
    Softplus,
}

impl Activation {
    /// Parses a tiny-cuda-nn activation name, case-insensitively: `None` (or
    /// `Linear`), `ReLU`, `Sigmoid`, `Exponential` (or `Exp`), `Softplus`.
    /// `None` for any other name.
    pub fn parse(s: &str) -> Option<Self> {
        Some(match s.to_ascii_lowercase().as_str() {
            "none" | "linear" => Self::None,
            "relu" => Self::ReLU,
            "sigmoid" => Self::Sigmoid,
            "exponential" | "exp" => Self::Exponential,
            "softplus" => Self::Softplus,
            _ => return None,
        })
    }
}

/// A fully connected network without biases (as tiny-cuda-nn's fully fused MLP).
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct MlpConfig {
    /// Width of every hidden layer (16..=128; default 64).
    pub n_neurons: u32,
    /// Number of hidden layers (at most 8; default 2).
    pub n_hidden_layers: u32,
    /// Hidden activation (ReLU is the one instant-ngp uses).
    pub activation: Activation,
    /// Activation of the output layer (default `None`, the identity).
    pub output_activation: Activation,
}

impl Default for MlpConfig {
    fn default() -> Self {
        Self { n_neurons: 64, n_hidden_layers: 2, activation: Activation::ReLU, output_activation: Activation::None }
    }
}

impl MlpConfig {
    /// Checks that `n_neurons` is in 16..=128, that there are at most 8 hidden
    /// layers and that the hidden activation is ReLU or None.
    pub fn validate(&self) -> Result<()> {
        if !(16..=128).contains(&self.n_neurons) {
            return Err(NgpError::InvalidConfig(format!(
                "network.n_neurons must be in 16..=128, got {}",
                self.n_neurons
            )));
        }
        if self.n_hidden_layers > 8 {
            return Err(NgpError::InvalidConfig(format!(
                "network.n_hidden_layers must be at most 8, got {}",
                self.n_hidden_layers
            )));
        }
        if !matches!(self.activation, Activation::ReLU | Activation::None) {
            return Err(NgpError::InvalidConfig("network.activation must be ReLU or None".into()));
        }
        Ok(())
    }
}

/// Adam with separate learning rates for the hash tables and the MLPs,
/// an exponential decay schedule and L2 regularisation on MLP weights only.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct AdamConfig {
    /// Learning rate of the MLP weights.
    pub learning_rate: f32,
    /// Learning rate of the hash tables.
    pub grid_learning_rate: f32,
    /// Decay of the first moment (default 0.9).
    pub beta1: f32,
    /// Decay of the second moment (default 0.99).
    pub beta2: f32,
    /// Added to the root of the second moment (default 1e-15).
    pub epsilon: f32,
    /// L2 regularisation of MLP weights (not hash tables).
    pub l2_reg: f32,
    /// Exponential decay: lr * decay_base^floor((step - decay_start) / decay_interval) after decay_start.
    pub decay_start: u32,
    /// Steps between two decays (default 10000; 0 disables the decay).
    pub decay_interval: u32,
    /// Factor applied at each decay (default 0.33).
    pub decay_base: f32,
    /// tiny-cuda-nn's `Ema` wrapper: after each step the evaluation weights
    /// become `decay * ema + (1 - decay) * params`, bias-corrected as
    /// tiny-cuda-nn does ([`crate::adam::ema_coefficients`]); evaluation,
    /// rendering and snapshots use them while training goes on with the raw
    /// weights. 0 (the default, and what older snapshots read) turns it off.
    #[serde(default)]
    pub ema_decay: f32,
}

impl Default for AdamConfig {
    fn default() -> Self {
        Self {
            learning_rate: 1e-2,
            grid_learning_rate: 1e-2,
            beta1: 0.9,
            beta2: 0.99,
            epsilon: 1e-15,
            l2_reg: 1e-6,
            decay_start: u32::MAX,
            decay_interval: 10_000,
            decay_base: 0.33,
            ema_decay: 0.0,
        }
    }
}

impl AdamConfig {
    /// The decay factor at `step` (0-based count of steps taken).
    pub fn decay(&self, step: u32) -> f32 {
        if step <= self.decay_start || self.decay_interval == 0 {
            1.0
        } else {
            self.decay_base.powi(((step - self.decay_start) / self.decay_interval) as i32)
        }
    }
}

/// Loss functions (tiny-cuda-nn names).
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
pub enum Loss {
    /// Squared error `(x - t)^2`.
    L2,
    /// Absolute error `|x - t|`.
    L1,
    /// Quadratic `0.5 d^2 / delta` for `|d| <= delta`, linear `|d| - 0.5 delta`
    /// beyond, with `d = x - t`.
    Huber {
        /// Where the quadratic part ends (0.1 when a preset leaves it out).
        delta: f32,
    },
    /// `(x - t)^2 / (x^2 + 0.01)`, the denominator held constant in the
    /// derivative (tiny-cuda-nn's RelativeL2).
    RelativeL2,
    /// Mean absolute percentage error: |x - t| / (|t| + 0.01) (instant-ngp's SDF loss).
    Mape,
}

impl Loss {
    /// The loss of one prediction `x` against `target`, and its derivative in x.
    #[inline]
    pub fn eval(self, x: f32, target: f32) -> (f32, f32) {
        let d = x - target;
        match self {
            Loss::L2 => (d * d, 2.0 * d),
            Loss::L1 => (
                d.abs(),
                if d > 0.0 {
                    1.0
                } else if d < 0.0 {
                    -1.0
                } else {
                    0.0
                },
            ),
            Loss::Huber { delta } => {
                if d.abs() <= delta {
                    (0.5 * d * d / delta, d / delta)
                } else {
                    (d.abs() - 0.5 * delta, d.signum())
                }
            }
            Loss::RelativeL2 => {
                // tiny-cuda-nn: (x - t)^2 / (x^2 + 0.01), denominator held constant.
                let s = x * x + 0.01;
                (d * d / s, 2.0 * d / s)
            }
            Loss::Mape => {
                let s = 1.0 / (target.abs() + 0.01);
                (d.abs() * s, if d == 0.0 { 0.0 } else { d.signum() * s })
            }
        }
    }

    /// Parses a tiny-cuda-nn loss `otype` (case-insensitive: `L2`, `L1`,
    /// `Huber`, `RelativeL2`, `MAPE`); Huber's `delta` is read from `obj`.
    /// `None` for an unknown name.
    pub fn parse(otype: &str, obj: Option<&Map<String, Value>>) -> Option<Self> {
        Some(match otype.to_ascii_lowercase().as_str() {
            "l2" => Loss::L2,
            "l1" => Loss::L1,
            "huber" => {
                Loss::Huber { delta: obj.and_then(|o| o.get("delta")).and_then(Value::as_f64).unwrap_or(0.1) as f32 }
            }
            "relativel2" => Loss::RelativeL2,
            "mape" => Loss::Mape,
            _ => return None,
        })
    }
}

/// Configuration of the image primitive: a 2D hash grid and an MLP to RGB.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct ImageConfig {
    /// The 2D hash grid (see [`ImageConfig::default`]).
    pub encoding: HashGridConfig,
    /// The MLP from the encoding to RGB (default 64 wide, 2 hidden layers).
    pub network: MlpConfig,
    /// Adam's settings (default: [`AdamConfig::default`], learning rate
    /// 1e-2, with an EMA of decay 0.95 for evaluation).
    pub optimizer: AdamConfig,
    /// Loss on each colour channel (default L2).
    pub loss: Loss,
    /// Pixel samples per training step.
    pub batch_size: u32,
}

impl Default for ImageConfig {
    /// instant-ngp's `configs/image/base.json` (16 levels x 2 features,
    /// N_min 16, a 64-wide MLP with 2 hidden layers, L2, Adam lr 1e-2) with
    /// two changes for the CPU: T = 2^19 instead of 2^24, so the model and
    /// its Adam state stay well under 1 GiB, and a per-level scale of 1.5
    /// (tiny-cuda-nn's image sample) instead of 2.0, so fewer levels are far
    /// finer than the image's pixels. Evaluation uses an EMA of the weights
    /// (decay 0.95, instant-ngp's NeRF value; its image preset has the Ema
    /// wrapper commented out): +0.44 dB sRGB on albert at 435 steps
    /// (docs/BENCHMARKS.md).
    fn default() -> Self {
        Self {
            encoding: HashGridConfig {
                n_levels: 16,
                n_features_per_level: 2,
                log2_hashmap_size: 19,
                base_resolution: 16,
                per_level_scale: 1.5,
                hashed: true,
                lattice: Lattice::Cubic,
            },
            network: MlpConfig::default(),
            optimizer: AdamConfig { ema_decay: 0.95, ..AdamConfig::default() },
            loss: Loss::L2,
            batch_size: 1 << 16,
        }
    }
}

impl ImageConfig {
    /// Checks the grid (including its size in 2D) and the network, and that
    /// `batch_size` is in 1..=4194304.
    pub fn validate(&self) -> Result<()> {
        self.encoding.validate()?;
        self.encoding.check_size(2)?;
        self.network.validate()?;
        if self.batch_size == 0 || self.batch_size > (1 << 22) {
            return Err(NgpError::InvalidConfig(format!("batch_size must be in 1..=4194304, got {}", self.batch_size)));
        }
        Ok(())
    }
}

/// Removes `//` line comments and `/* */` block comments outside strings
/// (instant-ngp's presets carry them).
pub fn strip_json_comments(s: &str) -> String {
    let b = s.as_bytes();
    let mut out = Vec::with_capacity(b.len());
    let (mut i, mut in_str) = (0, false);
    while i < b.len() {
        let c = b[i];
        if in_str {
            out.push(c);
            if c == b'\\' && i + 1 < b.len() {
                out.push(b[i + 1]);
                i += 1;
            } else if c == b'"' {
                in_str = false;
            }
            i += 1;
        } else if c == b'"' {
            in_str = true;
            out.push(c);
            i += 1;
        } else if c == b'/' && b.get(i + 1) == Some(&b'/') {
            while i < b.len() && b[i] != b'\n' {
                i += 1;
            }
        } else if c == b'/' && b.get(i + 1) == Some(&b'*') {
            i += 2;
            while i + 1 < b.len() && !(b[i] == b'*' && b[i + 1] == b'/') {
                i += 1;
            }
            i += 2;
        } else {
            out.push(c);
            i += 1;
        }
    }
    String::from_utf8(out).unwrap_or_default()
}

/// Reads the keys of one JSON object, rejecting the ones it was not asked for.
struct Section<'a> {
    name: String,
    map: &'a Map<String, Value>,
}

impl<'a> Section<'a> {
    fn new(name: &str, v: &'a Value) -> std::result::Result<Self, String> {
        match v.as_object() {
            Some(map) => Ok(Self { name: name.to_string(), map }),
            None => Err(format!("`{name}` must be an object")),
        }
    }

    fn check_keys(&self, allowed: &[&str]) -> std::result::Result<(), String> {
        for k in self.map.keys() {
            if !allowed.contains(&k.as_str()) {
                return Err(format!("unknown key `{}.{k}` (expected one of: {})", self.name, allowed.join(", ")));
            }
        }
        Ok(())
    }

    fn num(&self, key: &str) -> std::result::Result<Option<f64>, String> {
        match self.map.get(key) {
            None => Ok(None),
            Some(v) => v.as_f64().map(Some).ok_or_else(|| format!("`{}.{key}` must be a number, got {v}", self.name)),
        }
    }

    fn uint(&self, key: &str) -> std::result::Result<Option<u32>, String> {
        match self.num(key)? {
            None => Ok(None),
            Some(x) if x >= 0.0 && x.fract() == 0.0 && x <= u32::MAX as f64 => Ok(Some(x as u32)),
            Some(x) => Err(format!("`{}.{key}` must be a non-negative integer, got {x}", self.name)),
        }
    }

    fn str(&self, key: &str) -> std::result::Result<Option<&'a str>, String> {
        match self.map.get(key) {
            None => Ok(None),
            Some(v) => v.as_str().map(Some).ok_or_else(|| format!("`{}.{key}` must be a string, got {v}", self.name)),
        }
    }

    fn boolean(&self, key: &str) -> std::result::Result<Option<bool>, String> {
        match self.map.get(key) {
            None => Ok(None),
            Some(v) => {
                v.as_bool().map(Some).ok_or_else(|| format!("`{}.{key}` must be true or false, got {v}", self.name))
            }
        }
    }
}

/// Applies a tiny-cuda-nn `encoding` object onto `grid`.
pub fn apply_encoding_json(grid: &mut HashGridConfig, v: &Value) -> std::result::Result<(), String> {
    let s = Section::new("encoding", v)?;
    s.check_keys(&[
        "otype",
        "n_levels",
        "n_features_per_level",
        "log2_hashmap_size",
        "base_resolution",
        "per_level_scale",
        "interpolation",
        "hashed",
    ])?;
    match s.str("otype")? {
        None | Some("HashGrid") | Some("Grid") => {}
        Some("DenseGrid") => grid.hashed = false,
        Some("SimplexGrid") | Some("SimplexHashGrid") => grid.lattice = Lattice::Simplex,
        Some(o) => {
            return Err(format!("`encoding.otype` {o:?} is not supported (HashGrid, DenseGrid, SimplexGrid)"));
        }
    }
    if let Some(i) = s.str("interpolation")?
        && i != "Linear"
    {
        return Err(format!("`encoding.interpolation` {i:?} is not supported (Linear)"));
    }
    // Without a `per_level_scale`, the finest resolution is kept (instant-ngp
    // derives the scale from its desired finest resolution the same way), so
    // a preset of fewer levels spans the same resolutions.
    let (n_max, levels, base) = (grid.max_resolution(), grid.n_levels, grid.base_resolution);
    if let Some(x) = s.uint("n_levels")? {
        grid.n_levels = x;
    }
    if let Some(x) = s.uint("n_features_per_level")? {
        grid.n_features_per_level = x;
    }
    if let Some(x) = s.uint("log2_hashmap_size")? {
        grid.log2_hashmap_size = x;
    }
    if let Some(x) = s.uint("base_resolution")? {
        grid.base_resolution = x;
    }
    match s.num("per_level_scale")? {
        Some(x) => grid.per_level_scale = x as f32,
        None if (grid.n_levels, grid.base_resolution) != (levels, base) => {
            let spread = (grid.n_levels > 1 && grid.base_resolution > 0)
                .then(|| (n_max / grid.base_resolution as f32).powf(1.0 / (grid.n_levels - 1) as f32));
            grid.per_level_scale = spread.unwrap_or(1.0);
        }
        None => {}
    }
    if let Some(x) = s.boolean("hashed")? {
        grid.hashed = x;
    }
    Ok(())
}

/// Applies a tiny-cuda-nn `network` object onto `net`.
pub fn apply_network_json(net: &mut MlpConfig, v: &Value, name: &str) -> std::result::Result<(), String> {
    let s = Section::new(name, v)?;
    s.check_keys(&["otype", "activation", "output_activation", "n_neurons", "n_hidden_layers"])?;
    match s.str("otype")? {
        None | Some("FullyFusedMLP") | Some("CutlassMLP") | Some("MLP") => {}
        Some(o) => {
            return Err(format!("`{name}.otype` {o:?} is not supported (FullyFusedMLP, CutlassMLP)"));
        }
    }
    if let Some(a) = s.str("activation")? {
        net.activation = Activation::parse(a).ok_or_else(|| format!("`{name}.activation` {a:?} is unknown"))?;
    }
    if let Some(a) = s.str("output_activation")? {
        net.output_activation =
            Activation::parse(a).ok_or_else(|| format!("`{name}.output_activation` {a:?} is unknown"))?;
    }
    if let Some(x) = s.uint("n_neurons")? {
        net.n_neurons = x;
    }
    if let Some(x) = s.uint("n_hidden_layers")? {
        net.n_hidden_layers = x;
    }
    Ok(())
}

/// Applies a tiny-cuda-nn `optimizer` object (Adam, optionally wrapped in
/// ExponentialDecay and/or Ema, whose `decay` sets [`AdamConfig::ema_decay`];
/// an `Ema` without one gets tiny-cuda-nn's default 0.99) onto `adam`. As in
/// tiny-cuda-nn, an object without an `Ema` wrapper turns the EMA off.
pub fn apply_optimizer_json(adam: &mut AdamConfig, v: &Value) -> std::result::Result<(), String> {
    adam.ema_decay = 0.0;
    apply_optimizer_inner(adam, v, "optimizer")
}

fn apply_optimizer_inner(adam: &mut AdamConfig, v: &Value, name: &str) -> std::result::Result<(), String> {
    let s = Section::new(name, v)?;
    match s.str("otype")?.unwrap_or("Adam") {
        "ExponentialDecay" => {
            s.check_keys(&["otype", "decay_start", "decay_interval", "decay_base", "nested"])?;
            if let Some(x) = s.uint("decay_start")? {
                adam.decay_start = x;
            }
            if let Some(x) = s.uint("decay_interval")? {
                adam.decay_interval = x;
            }
            if let Some(x) = s.num("decay_base")? {
                adam.decay_base = x as f32;
            }
            if let Some(n) = s.map.get("nested") {
                apply_optimizer_inner(adam, n, &format!("{name}.nested"))?;
            }
        }
        "Ema" => {
            s.check_keys(&["otype", "decay", "nested", "full_precision"])?;
            let decay = s.num("decay")?.unwrap_or(0.99);
            if !(0.0..1.0).contains(&decay) {
                return Err(format!("`{name}.decay` must be in [0, 1), got {decay}"));
            }
            adam.ema_decay = decay as f32;
            if let Some(n) = s.map.get("nested") {
                apply_optimizer_inner(adam, n, &format!("{name}.nested"))?;
            }
        }
        "Adam" => {
            s.check_keys(&[
                "otype",
                "learning_rate",
                "grid_learning_rate",
                "beta1",
                "beta2",
                "epsilon",
                "l2_reg",
                "relative_decay",
                "absolute_decay",
                "adabound",
            ])?;
            if let Some(x) = s.num("learning_rate")? {
                adam.learning_rate = x as f32;
                adam.grid_learning_rate = x as f32;
            }
            if let Some(x) = s.num("grid_learning_rate")? {
                adam.grid_learning_rate = x as f32;
            }
            if let Some(x) = s.num("beta1")? {
                adam.beta1 = x as f32;
            }
            if let Some(x) = s.num("beta2")? {
                adam.beta2 = x as f32;
            }
            if let Some(x) = s.num("epsilon")? {
                adam.epsilon = x as f32;
            }
            if let Some(x) = s.num("l2_reg")? {
                adam.l2_reg = x as f32;
            }
        }
        o => {
            return Err(format!("`{name}.otype` {o:?} is not supported (Adam, ExponentialDecay, Ema)"));
        }
    }
    Ok(())
}

/// Applies a tiny-cuda-nn `loss` object.
pub fn apply_loss_json(loss: &mut Loss, v: &Value) -> std::result::Result<(), String> {
    let s = Section::new("loss", v)?;
    s.check_keys(&["otype", "delta"])?;
    let o = s.str("otype")?.ok_or("`loss.otype` is missing")?;
    *loss = Loss::parse(o, Some(s.map))
        .ok_or_else(|| format!("`loss.otype` {o:?} is unknown (L2, L1, Huber, RelativeL2, MAPE)"))?;
    Ok(())
}

/// Reads a JSON preset file (comments allowed) as a JSON object.
pub fn read_json_file(path: &Path) -> Result<Value> {
    let text = std::fs::read_to_string(path).map_err(|e| NgpError::io(path, e))?;
    let v: Value = serde_json::from_str(&strip_json_comments(&text))
        .map_err(|e| NgpError::Config { path: path.into(), reason: format!("malformed JSON: {e}") })?;
    if !v.is_object() {
        return Err(NgpError::Config { path: path.into(), reason: "the top level must be a JSON object".into() });
    }
    Ok(v)
}

/// Configuration of the SDF primitive: a 3D hash grid and an MLP to the
/// signed distance, trained on distances plus an Eikonal term.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct SdfConfig {
    /// The 3D hash grid (default 16 levels x 2 features, T = 2^19, N_min 16,
    /// finest resolution 2048).
    pub encoding: HashGridConfig,
    /// The MLP from the encoding to the signed distance (default 64 wide, 2
    /// hidden layers).
    pub network: MlpConfig,
    /// Adam's settings (default learning rate 1e-4 for both groups).
    pub optimizer: AdamConfig,
    /// Loss on the predicted distance (default MAPE).
    pub loss: Loss,
    /// lambda of the Eikonal term lambda * (|grad SDF| - 1)^2.
    pub eikonal_weight: f32,
    /// Distance samples per step (4/8 on the surface, 3/8 near it, 1/8 uniform).
    pub batch_size: u32,
}

impl Default for SdfConfig {
    /// instant-ngp's `configs/sdf/base.json`: 16 levels x 2 features,
    /// T = 2^19, N_min 16, a 64-wide MLP with 2 hidden layers, MAPE, Adam
    /// lr 1e-4 (0.9, 0.99, 1e-15) with L2 1e-6. Departures, each measured on
    /// the bunny (docs/BENCHMARKS.md): the finest resolution is 2048 (as
    /// instant-ngp's NeRF grid) instead of tiny-cuda-nn's default per-level
    /// scale 2.0; 2^14 samples per step (more steps in a CPU budget); and
    /// the seed's Eikonal term is off by default (`eikonal_weight`,
    /// `--eikonal`): with MAPE it cost throughput and lowered IoU slightly,
    /// and with L2 at lambda 0.1 it wrecked training.
    fn default() -> Self {
        Self {
            encoding: HashGridConfig::with_max_resolution(16, 2, 19, 16, 2048.0),
            network: MlpConfig::default(),
            optimizer: AdamConfig { learning_rate: 1e-4, grid_learning_rate: 1e-4, ..AdamConfig::default() },
            loss: Loss::Mape,
            eikonal_weight: 0.0,
            batch_size: 1 << 14,
        }
    }
}

impl SdfConfig {
    /// Checks the grid (including its size in 3D) and the network, that
    /// `batch_size` is in 64..=4194304 and that `eikonal_weight` is finite and
    /// non-negative.
    pub fn validate(&self) -> Result<()> {
        self.encoding.validate()?;
        self.encoding.check_size(3)?;
        self.network.validate()?;
        if !(64..=(1 << 22)).contains(&self.batch_size) {
            return Err(NgpError::InvalidConfig(format!(
                "batch_size must be in 64..=4194304, got {}",
                self.batch_size
            )));
        }
        if !(self.eikonal_weight.is_finite() && self.eikonal_weight >= 0.0) {
            return Err(NgpError::InvalidConfig(format!("eikonal_weight must be >= 0, got {}", self.eikonal_weight)));
        }
        Ok(())
    }

    /// Applies a tiny-cuda-nn style preset (`encoding`, `network`,
    /// `optimizer`, `loss`, `batch_size`, `eikonal_weight`).
    pub fn apply_json(&mut self, v: &Value) -> std::result::Result<(), String> {
        let parts = Parts {
            encoding: &mut self.encoding,
            network: &mut self.network,
            optimizer: &mut self.optimizer,
            loss: &mut self.loss,
            batch_size: &mut self.batch_size,
        };
        apply_parts(parts, v, &["eikonal_weight"])?;
        if let Some(w) = v.get("eikonal_weight") {
            self.eikonal_weight = w.as_f64().ok_or("`eikonal_weight` must be a number")? as f32;
        }
        Ok(())
    }

    /// Loads a preset file onto the defaults and validates the result; errors
    /// name the file.
    pub fn from_file(path: &Path) -> Result<Self> {
        load_preset(path, Self::default(), Self::apply_json, Self::validate)
    }
}

/// The pieces of a single-network preset.
struct Parts<'a> {
    encoding: &'a mut HashGridConfig,
    network: &'a mut MlpConfig,
    optimizer: &'a mut AdamConfig,
    loss: &'a mut Loss,
    batch_size: &'a mut u32,
}

/// Applies `encoding`, `network`, `optimizer`, `loss` and `batch_size`;
/// `extra` are further keys the caller handles.
fn apply_parts(p: Parts, v: &Value, extra: &[&str]) -> std::result::Result<(), String> {
    let s = Section::new("config", v)?;
    let mut keys = vec!["encoding", "network", "optimizer", "loss", "batch_size"];
    keys.extend_from_slice(extra);
    s.check_keys(&keys)?;
    if let Some(e) = v.get("encoding") {
        apply_encoding_json(p.encoding, e)?;
    }
    if let Some(n) = v.get("network") {
        apply_network_json(p.network, n, "network")?;
    }
    if let Some(o) = v.get("optimizer") {
        apply_optimizer_json(p.optimizer, o)?;
    }
    if let Some(l) = v.get("loss") {
        apply_loss_json(p.loss, l)?;
    }
    if let Some(b) = s.uint("batch_size")? {
        *p.batch_size = b;
    }
    Ok(())
}

/// Reads a preset file onto `defaults`, then validates; errors name the file.
fn load_preset<C>(
    path: &Path,
    mut defaults: C,
    apply: impl Fn(&mut C, &Value) -> std::result::Result<(), String>,
    validate: impl Fn(&C) -> Result<()>,
) -> Result<C> {
    let v = read_json_file(path)?;
    apply(&mut defaults, &v).map_err(|reason| NgpError::Config { path: path.into(), reason })?;
    validate(&defaults).map_err(|e| NgpError::Config { path: path.into(), reason: e.to_string() })?;
    Ok(defaults)
}

impl ImageConfig {
    /// Applies a tiny-cuda-nn style preset (`encoding`, `network`,
    /// `optimizer`, `loss`, `batch_size`) onto this configuration.
    pub fn apply_json(&mut self, v: &Value) -> std::result::Result<(), String> {
        let parts = Parts {
            encoding: &mut self.encoding,
            network: &mut self.network,
            optimizer: &mut self.optimizer,
            loss: &mut self.loss,
            batch_size: &mut self.batch_size,
        };
        apply_parts(parts, v, &[])
    }

    /// Loads a preset file onto the defaults.
    pub fn from_file(path: &Path) -> Result<Self> {
        load_preset(path, Self::default(), Self::apply_json, Self::validate)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn dense_grids_grow_as_the_sum_of_cubes_and_huge_ones_are_refused() {
        let mut g = HashGridConfig::with_max_resolution(8, 2, 19, 16, 128.0);
        g.hashed = false;
        let n = crate::grid::GridGeometry::count_params(&g, 3);
        let want: u64 = (0..8)
            .map(|l| {
                let r = ((16.0f32 * g.per_level_scale.powi(l) - 1.0).ceil() as u64) + 1;
                r.pow(3).div_ceil(8) * 8 * 2
            })
            .sum();
        assert_eq!(n, want);
        assert_eq!(n as usize, crate::grid::GridGeometry::new(&g, 3).n_params);
        assert!(g.check_size(3).is_ok());
        let mut big = HashGridConfig::nerf(1.0);
        big.hashed = false;
        let e = big.check_size(3).unwrap_err().to_string();
        assert!(e.contains("dense grid") && e.contains("GiB") && e.contains("2048"), "{e}");
        assert!(HashGridConfig::nerf(1.0).check_size(3).is_ok());
    }

    #[test]
    fn fuzz_regression_huge_resolutions_are_refused_not_overflowed() {
        // fuzz/regressions/config: the grid's u64 count of cells overflowed
        // (a panic in debug builds, a wrapped, too small count in release).
        let dir = Path::new(env!("CARGO_MANIFEST_DIR")).join("../../fuzz/regressions/config");
        for name in ["levels-32-scale-2.json", "base-resolution-u32-max.json"] {
            let text = std::fs::read_to_string(dir.join(name)).unwrap();
            let v: Value = serde_json::from_str(&strip_json_comments(&text)).unwrap();
            let mut image = ImageConfig::default();
            image.apply_json(&v).unwrap();
            let mut sdf = SdfConfig::default();
            sdf.apply_json(&v).unwrap();
            for e in [image.validate().unwrap_err(), sdf.validate().unwrap_err()] {
                let e = e.to_string();
                assert!(e.contains("the finest resolution") && e.contains("must be at most 2097152"), "{name}: {e}");
            }
        }
        // The finest allowed resolution passes; a dense grid of it is
        // refused by its size, counted without overflowing.
        let g = HashGridConfig {
            n_levels: 32,
            n_features_per_level: 8,
            log2_hashmap_size: 26,
            base_resolution: MAX_RESOLUTION,
            per_level_scale: 1.0,
            hashed: false,
            lattice: Lattice::Cubic,
        };
        g.validate().unwrap();
        for dims in [2, 3] {
            let e = g.check_size(dims).unwrap_err().to_string();
            assert!(e.contains("dense grid") && e.contains("GiB"), "{e}");
        }
        HashGridConfig { n_levels: 1, hashed: true, ..g }.check_size(3).unwrap();
    }

    #[test]
    fn nerf_grid_scale() {
        let g = HashGridConfig::nerf(1.0);
        // b = exp(ln(2048/16)/15) = 1.3819...
        assert!((g.per_level_scale - 1.381_912_8).abs() < 1e-5, "{}", g.per_level_scale);
    }

    #[test]
    fn fewer_levels_keep_the_finest_resolution() {
        // instant-ngp's configs/nerf/base.json (commit 3612ea5): 6 levels of
        // 8 features, no per_level_scale: the scale spans 16..2048 again.
        let mut c = crate::nerf::config::NerfConfig::for_aabb_scale(1.0);
        let v = serde_json::json!({"encoding": {"otype": "HashGrid", "n_levels": 6, "n_features_per_level": 8,
            "log2_hashmap_size": 19, "base_resolution": 16}});
        c.apply_json(&v).unwrap();
        let g = c.encoding;
        assert_eq!((g.n_levels, g.n_features_per_level), (6, 8));
        assert!((g.max_resolution() - 2048.0).abs() < 0.05, "{}", g.max_resolution());
        assert!((g.per_level_scale - 128f32.powf(0.2)).abs() < 1e-5, "{}", g.per_level_scale);
        // An explicit scale wins; a preset that keeps the levels keeps the scale bit for bit.
        let mut h = HashGridConfig::nerf(1.0);
        apply_encoding_json(&mut h, &serde_json::json!({"n_levels": 8, "per_level_scale": 2.0})).unwrap();
        assert_eq!(h.per_level_scale, 2.0);
        let mut k = HashGridConfig::nerf(1.0);
        apply_encoding_json(&mut k, &serde_json::json!({"log2_hashmap_size": 18})).unwrap();
        assert_eq!(k.per_level_scale, HashGridConfig::nerf(1.0).per_level_scale);
        // with_levels: the same span and table, fewer and wider levels.
        let w = HashGridConfig::nerf(4.0).with_levels(8, 4);
        assert_eq!((w.n_levels, w.n_features_per_level, w.log2_hashmap_size), (8, 4, 19));
        assert!((w.max_resolution() - 8192.0).abs() < 0.5, "{}", w.max_resolution());
        assert_eq!(w.n_output_dims(), 32);
    }

    #[test]
    fn instant_ngp_image_preset_parses() {
        let text = r#"{
            "loss": {"otype": "L2"},
            "optimizer": {
                // "otype": "Ema",
                "otype": "ExponentialDecay", "decay_start": 20000, "decay_interval": 10000, "decay_base": 0.33,
                "nested": {"otype": "Adam", "learning_rate": 1e-2, "beta1": 0.9, "beta2": 0.99, "epsilon": 1e-15, "l2_reg": 1e-6}
            },
            "encoding": {"otype": "HashGrid", "n_levels": 16, "n_features_per_level": 2, "log2_hashmap_size": 18, "base_resolution": 16},
            "network": {"otype": "FullyFusedMLP", "activation": "ReLU", "output_activation": "None", "n_neurons": 64, "n_hidden_layers": 2}
        }"#;
        let v: Value = serde_json::from_str(&strip_json_comments(text)).unwrap();
        let mut c = ImageConfig::default();
        c.apply_json(&v).unwrap();
        assert_eq!(c.encoding.log2_hashmap_size, 18);
        assert_eq!(c.optimizer.decay_start, 20000);
        assert_eq!(c.optimizer.decay(20000), 1.0);
        assert!((c.optimizer.decay(30001) - 0.33).abs() < 1e-6);
        c.validate().unwrap();
    }

    #[test]
    fn ema_wrapper_sets_its_decay() {
        // instant-ngp's configs/nerf/base.json: Ema(0.95) around ExponentialDecay around Adam.
        let v: Value = serde_json::from_str(
            r#"{"otype": "Ema", "decay": 0.95, "nested": {"otype": "ExponentialDecay", "decay_start": 20000,
                "nested": {"otype": "Adam", "learning_rate": 1e-2}}}"#,
        )
        .unwrap();
        let mut a = AdamConfig::default();
        assert_eq!(a.ema_decay, 0.0);
        apply_optimizer_json(&mut a, &v).unwrap();
        assert_eq!((a.ema_decay, a.decay_start, a.learning_rate), (0.95, 20000, 1e-2));
        // No decay: tiny-cuda-nn's default; out of range: an error naming the key.
        apply_optimizer_json(&mut a, &serde_json::json!({"otype": "Ema"})).unwrap();
        assert_eq!(a.ema_decay, 0.99);
        let e = apply_optimizer_json(&mut a, &serde_json::json!({"otype": "Ema", "decay": 1.0})).unwrap_err();
        assert!(e.contains("optimizer.decay"), "{e}");
        // An older configuration without the field reads as off.
        let mut old = serde_json::to_value(AdamConfig::default()).unwrap();
        old.as_object_mut().unwrap().remove("ema_decay");
        assert_eq!(serde_json::from_value::<AdamConfig>(old).unwrap().ema_decay, 0.0);
    }

    #[test]
    fn unknown_key_is_named() {
        let v: Value = serde_json::from_str(r#"{"encoding": {"otype": "HashGrid", "n_levles": 8}}"#).unwrap();
        let err = ImageConfig::default().apply_json(&v).unwrap_err();
        assert!(err.contains("encoding.n_levles"), "{err}");
        let v: Value = serde_json::from_str(r#"{"encoding": {"n_levels": "x"}}"#).unwrap();
        assert!(ImageConfig::default().apply_json(&v).unwrap_err().contains("must be a"));
    }

    #[test]
    fn comments_in_strings_survive() {
        assert_eq!(strip_json_comments(r#"{"a": "http://x"} // c"#).trim(), r#"{"a": "http://x"}"#);
    }

    #[test]
    fn losses_have_right_derivatives() {
        for loss in [Loss::L2, Loss::L1, Loss::Huber { delta: 0.1 }] {
            for &(x, t) in &[(0.3f32, 0.1f32), (0.05, 0.1), (-1.0, 0.5)] {
                let h = 1e-3;
                let fd = (loss.eval(x + h, t).0 - loss.eval(x - h, t).0) / (2.0 * h);
                let (_, g) = loss.eval(x, t);
                assert!((fd - g).abs() < 1e-2 * (1.0 + g.abs()), "{loss:?} {x} {t}: {fd} vs {g}");
            }
        }
    }
}
