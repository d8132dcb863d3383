//! Per-feature statistics exactly as LeRobot 0.6.1 computes them
//! (`lerobot/datasets/compute_stats.py`): min, max, mean, std, count and the histogram
//! quantiles q01, q10, q50, q90, q99, per episode, and their aggregation across episodes
//! (`aggregate_stats`: count-weighted means, parallel-algorithm variances, count-weighted
//! quantiles).
//!
//! Per-episode stats reproduce NumPy's arithmetic, so they match LeRobot's bit for bit:
//! the image sampling (`sample_indices`, `auto_downsample_height_width`), the dtype
//! promotion (float32 for float32/bool/uint8 data, float64 for int64; timestamps are
//! float64 in LeRobot's episode buffer), NumPy's summation order for means (sequential
//! over rows for multi-column batches, pairwise for one column), `E[x^2] - E[x]^2`
//! variances, and the quantile histogram (5000 bins over `[min - 1e-10, max + 1e-10]`,
//! edges from `np.linspace` in the data's precision). Aggregation across episodes is done
//! in f64 as LeRobot's is. Caveat: JPEG frames are decoded by the `image` crate, whose IDCT
//! may differ from libjpeg's (PIL) by a level here and there; PNG decoding is exact.
//!
//! What "bit for bit" is checked against: `curate/tests/fixtures/lerobot_stats.json`, the
//! output of LeRobot's own `compute_episode_stats` / `aggregate_stats` on fixed inputs,
//! written by `curate/tests/fixtures/regen_lerobot_stats.py` (run it with the project's
//! venv, redirecting stdout to the file, after a LeRobot upgrade). The unit test
//! `matches_lerobot_bit_for_bit` recomputes every case; `curate/tests/lerobot_interop.rs`
//! reruns the script (the file must not have drifted from the installed LeRobot) and compares
//! our stats with those LeRobot's writer stored for datasets it writes in the test run.

use std::path::Path;

use serde_json::{json, Value};

use crate::error::{CurateError, Result};
use crate::info::STATS_PATH;

/// LeRobot's `DEFAULT_QUANTILES`, with their key names.
pub const QUANTILES: [(&str, f64); 5] = [
    ("q01", 0.01),
    ("q10", 0.10),
    ("q50", 0.50),
    ("q90", 0.90),
    ("q99", 0.99),
];
pub const NUM_QUANTILE_BINS: usize = 5000;
/// The stat names of one feature, in LeRobot's order.
pub const STAT_NAMES: [&str; 10] = [
    "min", "max", "mean", "std", "count", "q01", "q10", "q50", "q90", "q99",
];

/// The statistics of one feature. Every vector has `shape.iter().product()` values.
#[derive(Debug, Clone, PartialEq)]
pub struct FeatureStats {
    /// `[n]` for an n-vector, `[1]` for a scalar, `[3, 1, 1]` for an RGB image.
    pub shape: Vec<usize>,
    pub min: Vec<f64>,
    pub max: Vec<f64>,
    pub mean: Vec<f64>,
    pub std: Vec<f64>,
    /// Frames (images: sampled frames) the stats were computed over.
    pub count: u64,
    /// Quantiles by key (`q01`...), in order. Old datasets may have none.
    pub quantiles: Vec<(String, Vec<f64>)>,
    /// Whether min/max/mean/std are float32 arrays in LeRobot's memory (a fresh episode's
    /// stats of float32, bool or image data). Aggregation then squares `std` in float32,
    /// as NumPy does (`s["std"] ** 2`). False for anything read back from disk.
    pub float32: bool,
}

impl FeatureStats {
    pub fn quantile(&self, key: &str) -> Option<&[f64]> {
        self.quantiles
            .iter()
            .find(|(k, _)| k == key)
            .map(|(_, v)| v.as_slice())
    }

    /// A stat by LeRobot name (`min`, `q50`, ...); `count` is returned as one float.
    pub fn stat(&self, name: &str) -> Option<Vec<f64>> {
        match name {
            "min" => Some(self.min.clone()),
            "max" => Some(self.max.clone()),
            "mean" => Some(self.mean.clone()),
            "std" => Some(self.std.clone()),
            "count" => Some(vec![self.count as f64]),
            q => self.quantile(q).map(|v| v.to_vec()),
        }
    }

    /// `{"min": [...], ..., "count": [n], "q01": [...]}` nested to `shape`.
    pub fn to_json(&self) -> Value {
        let mut m = serde_json::Map::new();
        m.insert("min".into(), nest(&self.min, &self.shape));
        m.insert("max".into(), nest(&self.max, &self.shape));
        m.insert("mean".into(), nest(&self.mean, &self.shape));
        m.insert("std".into(), nest(&self.std, &self.shape));
        m.insert("count".into(), json!([self.count]));
        for (k, v) in &self.quantiles {
            m.insert(k.clone(), nest(v, &self.shape));
        }
        Value::Object(m)
    }

    /// Parses one feature's stats object (as in stats.json).
    pub fn from_json(v: &Value, path: &str, feature: &str) -> Result<Self> {
        let field = |s: &str| format!("{feature}.{s}");
        let obj = v
            .as_object()
            .ok_or_else(|| CurateError::format(path, feature, "stats must be an object"))?;
        let get = |name: &str| -> Result<(Vec<f64>, Vec<usize>)> {
            let x = obj
                .get(name)
                .ok_or_else(|| CurateError::format(path, field(name), "missing"))?;
            flatten(x).ok_or_else(|| {
                CurateError::format(path, field(name), "not a (nested) list of numbers")
            })
        };
        let (min, shape) = get("min")?;
        let (max, _) = get("max")?;
        let (mean, _) = get("mean")?;
        let (std, _) = get("std")?;
        let count = match obj.get("count") {
            Some(Value::Number(n)) => n.as_f64(),
            Some(x) => flatten(x).and_then(|(v, _)| v.first().copied()),
            None => None,
        }
        .ok_or_else(|| CurateError::format(path, field("count"), "missing or not a number"))?;
        let mut quantiles = Vec::new();
        for (k, _) in QUANTILES {
            if obj.contains_key(k) {
                quantiles.push((k.to_string(), get(k)?.0));
            }
        }
        let n = min.len();
        for (name, len) in [("max", max.len()), ("mean", mean.len()), ("std", std.len())] {
            if len != n {
                return Err(CurateError::format(
                    path,
                    field(name),
                    format!("has {len} values, min has {n}"),
                ));
            }
        }
        Ok(FeatureStats {
            shape,
            min,
            max,
            mean,
            std,
            count: count as u64,
            quantiles,
            float32: false,
        })
    }
}

/// Stats of every feature, in feature order (stats.json, or one episode's).
#[derive(Debug, Clone, PartialEq, Default)]
pub struct Stats(pub Vec<(String, FeatureStats)>);

impl Stats {
    /// These stats as a stats.json (or the log) holds them: the in-memory `float32` flags of
    /// a fresh episode's stats cleared. What is folded onto stats read back from anywhere.
    pub fn into_stored(mut self) -> Stats {
        for (_, f) in self.0.iter_mut() {
            f.float32 = false;
        }
        self
    }

    /// Whether some feature's stats carry the in-memory `float32` flag (a fresh episode's
    /// own stats, which folding treats differently from the same numbers read back).
    pub fn has_float32_flags(&self) -> bool {
        self.0.iter().any(|(_, f)| f.float32)
    }

    pub fn get(&self, feature: &str) -> Option<&FeatureStats> {
        self.0.iter().find(|(k, _)| k == feature).map(|(_, s)| s)
    }

    pub fn keys(&self) -> impl Iterator<Item = &str> {
        self.0.iter().map(|(k, _)| k.as_str())
    }

    pub fn to_json(&self) -> Value {
        let mut m = serde_json::Map::new();
        for (k, s) in &self.0 {
            m.insert(k.clone(), s.to_json());
        }
        Value::Object(m)
    }

    /// stats.json text: the features in order (serde_json's map would sort them).
    pub fn to_json_bytes(&self) -> Vec<u8> {
        let ordered = OrderedStats(self);
        crate::fsio::to_json_pretty(&ordered)
    }

    pub fn from_json(v: &Value, path: &str) -> Result<Self> {
        let obj = v
            .as_object()
            .ok_or_else(|| CurateError::format(path, "<root>", "stats must be an object"))?;
        let mut out = Vec::new();
        for (k, s) in obj {
            out.push((k.clone(), FeatureStats::from_json(s, path, k)?));
        }
        Ok(Stats(out))
    }

    /// `root`'s meta/stats.json; `None` when there is no such file.
    pub(crate) fn load(root: &Path) -> Result<Option<Self>> {
        let bytes = match std::fs::read(root.join(STATS_PATH)) {
            Ok(b) => b,
            Err(e) if e.kind() == std::io::ErrorKind::NotFound => return Ok(None),
            Err(e) => return Err(CurateError::io(root.join(STATS_PATH), "read", e)),
        };
        let v: Value = serde_json::from_slice(&bytes).map_err(|source| CurateError::Json {
            path: STATS_PATH.into(),
            source,
        })?;
        Ok(Some(Stats::from_json(&v, STATS_PATH)?))
    }
}

/// Stats serialize as stats.json does, features in order (the log stores them so).
impl serde::Serialize for Stats {
    fn serialize<S: serde::Serializer>(&self, s: S) -> std::result::Result<S::Ok, S::Error> {
        OrderedStats(self).serialize(s)
    }
}

/// Reads a stats.json object keeping its feature order (serde_json's `Map` would sort it).
impl<'de> serde::Deserialize<'de> for Stats {
    fn deserialize<D: serde::Deserializer<'de>>(d: D) -> std::result::Result<Self, D::Error> {
        struct V;
        impl<'de> serde::de::Visitor<'de> for V {
            type Value = Stats;
            fn expecting(&self, f: &mut std::fmt::Formatter) -> std::fmt::Result {
                f.write_str("a stats.json object")
            }
            fn visit_map<A: serde::de::MapAccess<'de>>(
                self,
                mut m: A,
            ) -> std::result::Result<Stats, A::Error> {
                let mut out = Vec::new();
                while let Some((k, v)) = m.next_entry::<String, Value>()? {
                    let fs = FeatureStats::from_json(&v, "stats", &k)
                        .map_err(serde::de::Error::custom)?;
                    out.push((k, fs));
                }
                Ok(Stats(out))
            }
        }
        d.deserialize_map(V)
    }
}

struct OrderedStats<'a>(&'a Stats);

impl serde::Serialize for OrderedStats<'_> {
    fn serialize<S: serde::Serializer>(&self, s: S) -> std::result::Result<S::Ok, S::Error> {
        use serde::ser::SerializeMap;
        let mut m = s.serialize_map(Some(self.0 .0.len()))?;
        for (k, fs) in &self.0 .0 {
            m.serialize_entry(k, &OrderedFeatureStats(fs))?;
        }
        m.end()
    }
}

struct OrderedFeatureStats<'a>(&'a FeatureStats);

impl serde::Serialize for OrderedFeatureStats<'_> {
    fn serialize<S: serde::Serializer>(&self, s: S) -> std::result::Result<S::Ok, S::Error> {
        use serde::ser::SerializeMap;
        let f = self.0;
        let mut m = s.serialize_map(None)?;
        m.serialize_entry("min", &nest(&f.min, &f.shape))?;
        m.serialize_entry("max", &nest(&f.max, &f.shape))?;
        m.serialize_entry("mean", &nest(&f.mean, &f.shape))?;
        m.serialize_entry("std", &nest(&f.std, &f.shape))?;
        m.serialize_entry("count", &[f.count])?;
        for (k, v) in &f.quantiles {
            m.serialize_entry(k, &nest(v, &f.shape))?;
        }
        m.end()
    }
}

/// Nests a flat vector to `shape` (`[3,1,1]` -> `[[[r]],[[g]],[[b]]]`).
pub fn nest(values: &[f64], shape: &[usize]) -> Value {
    fn go(values: &[f64], shape: &[usize]) -> Value {
        match shape {
            [] | [_] => Value::Array(values.iter().map(|v| json_f64(*v)).collect()),
            [n, rest @ ..] => {
                let inner: usize = rest.iter().product();
                Value::Array(
                    (0..*n)
                        .map(|i| go(&values[i * inner..(i + 1) * inner], rest))
                        .collect(),
                )
            }
        }
    }
    go(values, shape)
}

fn json_f64(v: f64) -> Value {
    // NaN/inf are not JSON; Python's json writes NaN, which serde_json cannot, so null.
    serde_json::Number::from_f64(v)
        .map(Value::Number)
        .unwrap_or(Value::Null)
}

/// Flattens a nested list of numbers, returning the values and the nesting shape.
pub fn flatten(v: &Value) -> Option<(Vec<f64>, Vec<usize>)> {
    fn shape_of(v: &Value, shape: &mut Vec<usize>) {
        if let Value::Array(a) = v {
            shape.push(a.len());
            if let Some(first) = a.first() {
                shape_of(first, shape);
            }
        }
    }
    fn go(v: &Value, out: &mut Vec<f64>) -> bool {
        match v {
            Value::Number(n) => {
                out.push(n.as_f64().unwrap_or(f64::NAN));
                true
            }
            Value::Null => {
                out.push(f64::NAN);
                true
            }
            Value::Array(a) => a.iter().all(|x| go(x, out)),
            _ => false,
        }
    }
    let mut out = Vec::new();
    if !go(v, &mut out) {
        return None;
    }
    let mut shape = Vec::new();
    shape_of(v, &mut shape);
    if shape.is_empty() {
        shape.push(1);
    }
    Some((out, shape))
}

// ---------------------------------------------------------------------------------------
// Computing one episode's stats
// ---------------------------------------------------------------------------------------

/// The arithmetic NumPy uses for a feature: float32 for float32, bool and uint8 images
/// (`np.result_type(dtype, np.float32)`), float64 for int64 and float64.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Precision {
    F32,
    F64,
}

/// One episode's values of one feature.
pub enum ColumnData<'a> {
    /// Row-major `[frames, dim]`.
    F32 {
        values: &'a [f32],
        dim: usize,
    },
    F64 {
        values: &'a [f64],
        dim: usize,
    },
    I64(&'a [i64]),
    Bool(&'a [bool]),
    /// Encoded PNG/JPEG frames (decoded, sampled and downsampled as LeRobot does).
    Images(&'a [Vec<u8>]),
}

/// The statistics of one dimension.
struct DimStats {
    min: f64,
    max: f64,
    mean: f64,
    std: f64,
    quantiles: [f64; 5],
    edge_quantiles: [bool; 5],
}

/// `estimate_num_samples` then `sample_indices`: which frames LeRobot decodes for image stats.
pub fn sample_indices(len: usize) -> Vec<usize> {
    if len == 0 {
        return Vec::new();
    }
    let min_samples = len.min(100);
    let pow = (len as f64).powf(0.75) as usize;
    let num = min_samples.max(pow.min(10_000));
    if num == 1 {
        return vec![0];
    }
    // np.round(np.linspace(0, len - 1, num)) with round-half-to-even.
    let step = (len - 1) as f64 / (num - 1) as f64;
    let mut out: Vec<usize> = (0..num)
        .map(|i| (i as f64 * step).round_ties_even() as usize)
        .collect();
    out[num - 1] = len - 1;
    out
}

/// Histogram bin edges as `np.linspace(min - 1e-10, max + 1e-10, 5001)` in the given
/// precision.
fn bin_edges(min: f64, max: f64, p: Precision) -> Vec<f64> {
    let n = NUM_QUANTILE_BINS;
    match p {
        Precision::F64 => {
            let lo = min - 1e-10;
            let hi = max + 1e-10;
            let delta = hi - lo;
            let step = delta / n as f64;
            let mut e: Vec<f64> = if step == 0.0 {
                (0..=n)
                    .map(|i| (i as f64 / n as f64) * delta + lo)
                    .collect()
            } else {
                (0..=n).map(|i| i as f64 * step + lo).collect()
            };
            e[n] = hi;
            e
        }
        Precision::F32 => {
            let pad = 1e-10_f32;
            let lo = min as f32 - pad;
            let hi = max as f32 + pad;
            let delta = hi - lo;
            let step = delta / n as f32;
            let mut e: Vec<f64> = if step == 0.0 {
                (0..=n)
                    .map(|i| ((i as f32 / n as f32) * delta + lo) as f64)
                    .collect()
            } else {
                (0..=n).map(|i| (i as f32 * step + lo) as f64).collect()
            };
            e[n] = hi as f64;
            e
        }
    }
}

/// The bin of `x` as `np.histogram` assigns it (right edge open, last bin closed).
fn bin_of(edges: &[f64], x: f64) -> Option<usize> {
    let last = edges.len() - 1;
    if x < edges[0] || x > edges[last] {
        return None;
    }
    if x == edges[last] {
        return Some(last - 1);
    }
    // number of edges <= x, minus one
    let k = edges.partition_point(|e| *e <= x);
    Some(k - 1)
}

/// `RunningQuantileStats._compute_single_quantile`.
fn quantile_from_hist(cumsum: &[f64], edges: &[f64], target: f64, p: Precision) -> (f64, bool) {
    let idx = cumsum.partition_point(|c| *c < target);
    if idx == 0 {
        return (edges[0], true);
    }
    if idx >= cumsum.len() {
        return (edges[edges.len() - 1], true);
    }
    let before = cumsum[idx - 1];
    let in_bin = cumsum[idx] - before;
    if in_bin == 0.0 {
        return (edges[idx], true);
    }
    let fraction = (target - before) / in_bin;
    let width = match p {
        Precision::F32 => (edges[idx + 1] as f32 - edges[idx] as f32) as f64,
        Precision::F64 => edges[idx + 1] - edges[idx],
    };
    (edges[idx] + fraction * width, false)
}

/// f32 or f64, for `pairwise` (`Default` is 0.0).
trait Summand: Copy + Default + std::ops::Add<Output = Self> + std::ops::AddAssign {}
impl Summand for f32 {}
impl Summand for f64 {}

/// NumPy's `pairwise_sum` (loops_utils.h), as `np.sum` runs it over a contiguous axis,
/// starting from the identity 0; one body for float32 and float64 (NumPy's is a template too),
/// each summed in its own precision.
fn pairwise<T: Summand>(a: &[T]) -> T {
    fn go<T: Summand>(a: &[T]) -> T {
        let n = a.len();
        if n < 8 {
            let mut r = T::default();
            for v in a {
                r += *v;
            }
            r
        } else if n <= 128 {
            let mut r = [T::default(); 8];
            r.copy_from_slice(&a[..8]);
            let mut i = 8;
            while i < n - (n % 8) {
                for j in 0..8 {
                    r[j] += a[i + j];
                }
                i += 8;
            }
            let mut res = ((r[0] + r[1]) + (r[2] + r[3])) + ((r[4] + r[5]) + (r[6] + r[7]));
            while i < n {
                res += a[i];
                i += 1;
            }
            res
        } else {
            let mut n2 = n / 2;
            n2 -= n2 % 8;
            go(&a[..n2]) + go(&a[n2..])
        }
    }
    // `0 + sum`: a sum of -0.0 values comes out as 0.0, as in NumPy.
    T::default() + go(a)
}

/// `np.mean(batch, axis=0)` and `np.mean(batch**2, axis=0)` of one dimension, in NumPy's
/// summation order: sequential when the batch has several columns (the reduction is the
/// outer loop), pairwise when it has one; float32 sums are divided in float64
/// (`true_divide(sum, np.intp(n))`) and rounded back.
#[derive(Clone, Copy)]
struct Moments {
    mean: f64,
    mean_sq: f64,
}

fn moments_f32(values: &[f32], sequential: bool) -> Moments {
    let n = values.len() as f64;
    let (s, sq) = if sequential {
        let mut s = 0.0f32;
        let mut sq = 0.0f32;
        for v in values {
            s += *v;
            sq += *v * *v;
        }
        (s, sq)
    } else {
        let squares: Vec<f32> = values.iter().map(|v| v * v).collect();
        (pairwise(values), pairwise(&squares))
    };
    Moments {
        mean: (s as f64 / n) as f32 as f64,
        mean_sq: (sq as f64 / n) as f32 as f64,
    }
}

fn moments_f64(values: &[f64], sequential: bool) -> Moments {
    let n = values.len() as f64;
    let (s, sq) = if sequential {
        values
            .iter()
            .fold((0.0, 0.0), |(s, q), v| (s + v, q + v * v))
    } else {
        let squares: Vec<f64> = values.iter().map(|v| v * v).collect();
        (pairwise(values), pairwise(&squares))
    };
    Moments {
        mean: s / n,
        mean_sq: sq / n,
    }
}

/// `variance = mean_sq - mean**2; std = sqrt(max(0, variance))` in the data's precision.
fn std_of(m: Moments, p: Precision) -> f64 {
    match p {
        Precision::F32 => {
            let var = m.mean_sq as f32 - (m.mean as f32) * (m.mean as f32);
            var.max(0.0).sqrt() as f64
        }
        Precision::F64 => (m.mean_sq - m.mean * m.mean).max(0.0).sqrt(),
    }
}

/// Min, max and histogram quantiles of a weighted sample (`(value, how many times)`, any
/// order); `n` is the total weight. The second array says which quantiles are bin edges
/// returned as is (float32 in NumPy for float32 data) rather than interpolated (float64).
fn extrema_quantiles(
    pairs: &[(f64, u64)],
    n: u64,
    p: Precision,
) -> (f64, f64, [f64; 5], [bool; 5]) {
    let mut min = f64::INFINITY;
    let mut max = f64::NEG_INFINITY;
    for &(v, c) in pairs {
        if c > 0 {
            min = min.min(v);
            max = max.max(v);
        }
    }
    let edges = bin_edges(min, max, p);
    let mut hist = vec![0.0f64; NUM_QUANTILE_BINS];
    for &(v, c) in pairs {
        if let Some(b) = bin_of(&edges, v) {
            hist[b] += c as f64;
        }
    }
    let mut acc = 0.0;
    for h in hist.iter_mut() {
        acc += *h;
        *h = acc;
    }
    let mut quantiles = [0.0; 5];
    let mut is_edge = [false; 5];
    for (i, (_, q)) in QUANTILES.iter().enumerate() {
        let (v, e) = quantile_from_hist(&hist, &edges, q * n as f64, p);
        quantiles[i] = v;
        is_edge[i] = e;
    }
    (min, max, quantiles, is_edge)
}

/// One dimension's stats: `RunningQuantileStats` for two or more rows, else
/// `_compute_basic_stats` (std 0, quantiles = mean).
fn dim_stats(pairs: &[(f64, u64)], n: u64, m: Moments, p: Precision) -> DimStats {
    if n < 2 {
        let (min, max, _, _) = extrema_quantiles(pairs, n, p);
        return DimStats {
            min,
            max,
            mean: m.mean,
            std: 0.0,
            quantiles: [m.mean; 5],
            edge_quantiles: [false; 5],
        };
    }
    let (min, max, quantiles, edge_quantiles) = extrema_quantiles(pairs, n, p);
    DimStats {
        min,
        max,
        mean: m.mean,
        std: std_of(m, p),
        quantiles,
        edge_quantiles,
    }
}

/// Run-length pairs of a column (sorted first, so repeated values collapse).
fn pairs_of(values: impl Iterator<Item = f64>) -> Vec<(f64, u64)> {
    let mut v: Vec<f64> = values.collect();
    v.sort_by(|a, b| a.total_cmp(b));
    let mut pairs: Vec<(f64, u64)> = Vec::new();
    for x in v {
        match pairs.last_mut() {
            Some((last, c)) if *last == x => *c += 1,
            _ => pairs.push((x, 1)),
        }
    }
    pairs
}

fn assemble(
    dims: Vec<DimStats>,
    shape: Vec<usize>,
    count: u64,
    scale: Option<f64>,
    p: Precision,
) -> FeatureStats {
    let per = |f: &dyn Fn(&DimStats) -> f64| -> Vec<f64> {
        dims.iter()
            .map(|d| match scale {
                // a float32 array / 255.0 stays float32 in NumPy
                Some(s) => (f(d) as f32 / s as f32) as f64,
                None => f(d),
            })
            .collect()
    };
    let mut quantiles = Vec::new();
    for (i, (k, _)) in QUANTILES.iter().enumerate() {
        // np.array(q_values) is float32 only when every value is a float32 bin edge.
        let all_f32 = dims.iter().all(|d| d.edge_quantiles[i]);
        let v = dims
            .iter()
            .map(|d| match scale {
                Some(s) if all_f32 => (d.quantiles[i] as f32 / s as f32) as f64,
                Some(s) => d.quantiles[i] / s,
                None => d.quantiles[i],
            })
            .collect();
        quantiles.push((k.to_string(), v));
    }
    FeatureStats {
        min: per(&|d| d.min),
        max: per(&|d| d.max),
        mean: per(&|d| d.mean),
        std: per(&|d| d.std),
        shape,
        count,
        quantiles,
        float32: p == Precision::F32,
    }
}

/// Decodes an encoded frame to interleaved RGB8, with its width and height.
pub fn decode_rgb8(bytes: &[u8], what: &str) -> Result<(Vec<u8>, usize, usize)> {
    let img = image::load_from_memory(bytes).map_err(|source| CurateError::Image {
        what: what.to_string(),
        source,
    })?;
    let rgb = img.to_rgb8();
    let (w, h) = (rgb.width() as usize, rgb.height() as usize);
    Ok((rgb.into_raw(), w, h))
}

fn f32_vector_stats(values: &[f32], dim: usize) -> FeatureStats {
    let n = values.len().checked_div(dim).unwrap_or(0);
    let dims = (0..dim)
        .map(|d| {
            let col: Vec<f32> = (0..n).map(|i| values[i * dim + d]).collect();
            let m = moments_f32(&col, dim > 1);
            dim_stats(
                &pairs_of(col.iter().map(|v| *v as f64)),
                n as u64,
                m,
                Precision::F32,
            )
        })
        .collect();
    assemble(dims, vec![dim], n as u64, None, Precision::F32)
}

fn f64_vector_stats(values: &[f64], dim: usize) -> FeatureStats {
    let n = values.len().checked_div(dim).unwrap_or(0);
    let dims = (0..dim)
        .map(|d| {
            let col: Vec<f64> = (0..n).map(|i| values[i * dim + d]).collect();
            let m = moments_f64(&col, dim > 1);
            dim_stats(&pairs_of(col.iter().copied()), n as u64, m, Precision::F64)
        })
        .collect();
    assemble(dims, vec![dim], n as u64, None, Precision::F64)
}

/// One episode's stats of one feature, as `compute_episode_stats` makes them.
pub fn feature_stats(data: ColumnData<'_>, what: &str) -> Result<FeatureStats> {
    Ok(match data {
        ColumnData::F32 { values, dim } => f32_vector_stats(values, dim),
        ColumnData::F64 { values, dim } => f64_vector_stats(values, dim),
        // int64 data is promoted to float64 (np.result_type(int64, float32))
        ColumnData::I64(values) => {
            let v: Vec<f64> = values.iter().map(|x| *x as f64).collect();
            f64_vector_stats(&v, 1)
        }
        // bool data is promoted to float32
        ColumnData::Bool(values) => {
            let v: Vec<f32> = values.iter().map(|b| if *b { 1.0 } else { 0.0 }).collect();
            f32_vector_stats(&v, 1)
        }
        ColumnData::Images(frames) => image_stats(frames, what)?,
    })
}

/// The pixels LeRobot uses from one decoded frame (`auto_downsample_height_width` with
/// target 150, threshold 300), interleaved RGB, in row-major order.
fn downsampled(rgb: Vec<u8>, w: usize, h: usize) -> Vec<u8> {
    let f = if w.max(h) < 300 {
        return rgb;
    } else if w > h {
        (w / 150).max(1)
    } else {
        (h / 150).max(1)
    };
    let mut out = Vec::with_capacity((h / f + 1) * (w / f + 1) * 3);
    for y in (0..h).step_by(f) {
        let row = &rgb[y * w * 3..(y + 1) * w * 3];
        for x in (0..w).step_by(f) {
            out.extend_from_slice(&row[x * 3..x * 3 + 3]);
        }
    }
    out
}

/// Per-channel stats over the sampled, downsampled frames, scaled to [0, 1]; shape (3,1,1).
fn image_stats(frames: &[Vec<u8>], what: &str) -> Result<FeatureStats> {
    image_stats_threads(frames, what, 1)
}

/// [`image_stats`] with the sampled frames decoded on `threads` threads.
pub(crate) fn image_stats_threads(
    frames: &[Vec<u8>],
    what: &str,
    threads: usize,
) -> Result<FeatureStats> {
    let idx = sample_indices(frames.len());
    let decode = |i: usize| -> Result<Vec<u8>> {
        let (rgb, w, h) = decode_rgb8(&frames[i], &format!("{what} frame {i}"))?;
        Ok(downsampled(rgb, w, h))
    };
    let decoded: Vec<Vec<u8>> = if threads <= 1 || idx.len() < 16 {
        idx.iter().map(|&i| decode(i)).collect::<Result<_>>()?
    } else {
        let per = idx.len().div_ceil(threads);
        std::thread::scope(|s| {
            let jobs: Vec<_> = idx
                .chunks(per)
                .map(|part| {
                    s.spawn(move || part.iter().map(|&i| decode(i)).collect::<Result<Vec<_>>>())
                })
                .collect();
            let mut all = Vec::with_capacity(idx.len());
            for j in jobs {
                all.extend(j.join().expect("image decoding thread panicked")?);
            }
            Ok::<_, CurateError>(all)
        })?
    };
    let mut counts = [[0u64; 256]; 3];
    // Sequential float32 sums in NumPy's order (image, row, column) per channel.
    let mut sum = [0.0f32; 3];
    let mut sum_sq = [0.0f32; 3];
    for px in decoded.iter().flat_map(|d| d.chunks_exact(3)) {
        for c in 0..3 {
            let v = px[c];
            counts[c][v as usize] += 1;
            let fv = v as f32;
            sum[c] += fv;
            sum_sq[c] += fv * fv;
        }
    }
    let dims = (0..3)
        .map(|c| {
            let total: u64 = counts[c].iter().sum();
            let pairs: Vec<(f64, u64)> = counts[c]
                .iter()
                .enumerate()
                .map(|(v, n)| (v as f64, *n))
                .collect();
            let m = Moments {
                mean: (sum[c] as f64 / total as f64) as f32 as f64,
                mean_sq: (sum_sq[c] as f64 / total as f64) as f32 as f64,
            };
            dim_stats(&pairs, total, m, Precision::F32)
        })
        .collect();
    Ok(assemble(
        dims,
        vec![3, 1, 1],
        idx.len() as u64,
        Some(255.0),
        Precision::F32,
    ))
}

// ---------------------------------------------------------------------------------------
// Aggregation
// ---------------------------------------------------------------------------------------

/// `aggregate_feature_stats`: one feature's stats over several episodes (or datasets).
pub fn aggregate_feature(list: &[&FeatureStats]) -> FeatureStats {
    if list.len() == 1 {
        return list[0].clone();
    }
    let n = list[0].min.len();
    let total: u64 = list.iter().map(|s| s.count).sum();
    let tc = total as f64;
    let mut min = vec![f64::INFINITY; n];
    let mut max = vec![f64::NEG_INFINITY; n];
    let mut mean = vec![0.0; n];
    for s in list {
        for i in 0..n {
            min[i] = min[i].min(s.min[i]);
            max[i] = max[i].max(s.max[i]);
            mean[i] += s.mean[i] * s.count as f64;
        }
    }
    for m in mean.iter_mut() {
        *m /= tc;
    }
    let mut var = vec![0.0; n];
    for s in list {
        for i in 0..n {
            let d = s.mean[i] - mean[i];
            let v = if s.float32 {
                (s.std[i] as f32 * s.std[i] as f32) as f64
            } else {
                s.std[i] * s.std[i]
            };
            var[i] += (v + d * d) * s.count as f64;
        }
    }
    let std = var.iter().map(|v| (v / tc).sqrt()).collect();
    let mut quantiles = Vec::new();
    for (k, _) in &list[0].quantiles {
        if list.iter().all(|s| s.quantile(k).is_some()) {
            let mut q = vec![0.0; n];
            for s in list {
                let v = s.quantile(k).unwrap_or_default();
                for i in 0..n {
                    q[i] += v[i] * s.count as f64;
                }
            }
            quantiles.push((k.clone(), q.into_iter().map(|x| x / tc).collect()));
        }
    }
    FeatureStats {
        shape: list[0].shape.clone(),
        min,
        max,
        mean,
        std,
        count: total,
        quantiles,
        float32: false,
    }
}

/// `aggregate_stats`: the union of the features, each aggregated over the stats that have it.
/// Feature order: first appearance.
pub fn aggregate(list: &[&Stats]) -> Stats {
    let mut keys: Vec<&str> = Vec::new();
    for s in list {
        for k in s.keys() {
            if !keys.contains(&k) {
                keys.push(k);
            }
        }
    }
    let out = keys
        .into_iter()
        .map(|k| {
            let with: Vec<&FeatureStats> = list.iter().filter_map(|s| s.get(k)).collect();
            (k.to_string(), aggregate_feature(&with))
        })
        .collect();
    Stats(out)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn sample_indices_like_lerobot() {
        // np.round(np.linspace(0, n-1, estimate_num_samples(n))).astype(int)
        assert_eq!(sample_indices(1), vec![0]);
        assert_eq!(sample_indices(3), vec![0, 1, 2]);
        let s = sample_indices(500);
        assert_eq!(s.len(), 105); // int(500 ** 0.75) == 105
        assert_eq!(s[0], 0);
        assert_eq!(*s.last().unwrap(), 499);
        assert_eq!(sample_indices(50).len(), 50);
        assert_eq!(sample_indices(150).len(), 100);
    }

    #[test]
    fn nest_and_flatten_roundtrip() {
        let v = nest(&[0.1, 0.2, 0.3], &[3, 1, 1]);
        assert_eq!(v, json!([[[0.1]], [[0.2]], [[0.3]]]));
        let (flat, shape) = flatten(&v).unwrap();
        assert_eq!(flat, vec![0.1, 0.2, 0.3]);
        assert_eq!(shape, vec![3, 1, 1]);
    }

    /// The frozen LeRobot values: `curate/tests/fixtures/lerobot_stats.json`, written by
    /// `curate/tests/fixtures/regen_lerobot_stats.py` (LeRobot 0.6.1's own
    /// `compute_episode_stats` and `aggregate_stats` on fixed inputs; the interop test reruns
    /// the script and requires the same file). Our stats must be identical, not just close.
    const LEROBOT_STATS: &str = include_str!("../tests/fixtures/lerobot_stats.json");

    fn ints(v: &Value) -> Vec<i64> {
        flatten(v).unwrap().0.iter().map(|x| *x as i64).collect()
    }

    /// One fixture episode's stats, computed by us from its values.
    fn fixture_episode_stats(case: &Value) -> FeatureStats {
        let name = case["name"].as_str().unwrap();
        let shape: Vec<usize> = ints(&case["shape"]).iter().map(|x| *x as usize).collect();
        let values = &case["values"];
        match (
            case["dtype"].as_str().unwrap(),
            case["buffer_dtype"].as_str().unwrap(),
        ) {
            ("image", "uint8") => {
                let (h, w) = (shape[0] as u32, shape[1] as u32);
                let frames: Vec<Vec<u8>> = values
                    .as_array()
                    .unwrap()
                    .iter()
                    .map(|f| {
                        let px: Vec<u8> = ints(f).iter().map(|x| *x as u8).collect();
                        let img = image::RgbImage::from_raw(w, h, px).unwrap();
                        let mut png = Vec::new();
                        img.write_to(&mut std::io::Cursor::new(&mut png), image::ImageFormat::Png)
                            .unwrap();
                        png
                    })
                    .collect();
                feature_stats(ColumnData::Images(&frames), name).unwrap()
            }
            (_, "float32") => {
                let v: Vec<f32> = flatten(values)
                    .unwrap()
                    .0
                    .iter()
                    .map(|x| *x as f32)
                    .collect();
                let dim = shape.iter().product();
                feature_stats(ColumnData::F32 { values: &v, dim }, name).unwrap()
            }
            (_, "float64") => {
                let v = flatten(values).unwrap().0;
                let dim = shape.iter().product();
                feature_stats(ColumnData::F64 { values: &v, dim }, name).unwrap()
            }
            (_, "int64") => feature_stats(ColumnData::I64(&ints(values)), name).unwrap(),
            (_, "bool") => {
                let v: Vec<bool> = values
                    .as_array()
                    .unwrap()
                    .iter()
                    .map(|b| b.as_bool().unwrap())
                    .collect();
                feature_stats(ColumnData::Bool(&v), name).unwrap()
            }
            (d, b) => panic!("{name}: fixture dtype {d} (buffer {b}) not covered"),
        }
    }

    fn assert_same(ours: &FeatureStats, theirs: &FeatureStats, what: &str) {
        assert_eq!(ours.count, theirs.count, "{what}: count");
        assert_eq!(ours.shape, theirs.shape, "{what}: shape");
        for s in STAT_NAMES {
            assert_eq!(ours.stat(s), theirs.stat(s), "{what}: {s}");
        }
    }

    #[test]
    fn matches_lerobot_bit_for_bit() {
        let fixture: Value = serde_json::from_str(LEROBOT_STATS).unwrap();
        assert_eq!(
            fixture["lerobot"], "0.6.1",
            "the module doc names the LeRobot version"
        );
        let mut ours = std::collections::HashMap::new();
        for case in fixture["episodes"].as_array().unwrap() {
            let name = case["name"].as_str().unwrap();
            let theirs = FeatureStats::from_json(&case["stats"], "fixture", name).unwrap();
            let s = fixture_episode_stats(case);
            assert_same(&s, &theirs, name);
            ours.insert(name.to_string(), s);
        }
        assert!(ours.len() >= 10, "fixture has {} episodes", ours.len());
        let aggregates = fixture["aggregates"].as_array().unwrap();
        assert!(!aggregates.is_empty());
        for agg in aggregates {
            let parts: Vec<&FeatureStats> = agg["of"]
                .as_array()
                .unwrap()
                .iter()
                .map(|p| &ours[p.as_str().unwrap()])
                .collect();
            let got = match agg["mode"].as_str().unwrap() {
                "all" => aggregate_feature(&parts),
                "incremental" => parts[1..]
                    .iter()
                    .fold(parts[0].clone(), |acc, s| aggregate_feature(&[&acc, s])),
                m => panic!("aggregate mode {m}"),
            };
            let what = format!("aggregate {} ({})", agg["name"], agg["mode"]);
            let theirs = FeatureStats::from_json(&agg["stats"], "fixture", &what).unwrap();
            assert_same(&got, &theirs, &what);
        }
    }

    #[test]
    fn pairwise_sum_is_numpys() {
        // For n > 128 NumPy splits at n/2 rounded down to a multiple of 8; with values whose
        // float32 sum depends on the order, a sequential sum differs.
        let v: Vec<f32> = (0..1000)
            .map(|i| {
                if i % 3 == 0 {
                    1e7
                } else {
                    0.3 + i as f32 * 1e-3
                }
            })
            .collect();
        let seq: f32 = v.iter().sum();
        let pw = pairwise(&v);
        assert_ne!(pw, seq);
        let halves = pairwise(&v[..496]) + pairwise(&v[496..]);
        assert_eq!(pw, halves);
    }

    #[test]
    fn single_frame_uses_basic_stats() {
        let s = feature_stats(
            ColumnData::F32 {
                values: &[1.5, -2.0],
                dim: 2,
            },
            "x",
        )
        .unwrap();
        assert_eq!(s.count, 1);
        assert_eq!(s.min, vec![1.5, -2.0]);
        assert_eq!(s.std, vec![0.0, 0.0]);
        assert_eq!(s.quantile("q50").unwrap(), &[1.5, -2.0]);
    }

    #[test]
    fn aggregate_matches_pooled_moments() {
        let a: Vec<f32> = (0..10).map(|i| i as f32).collect();
        let b: Vec<f32> = (10..30).map(|i| (i * i) as f32 / 7.0).collect();
        let all: Vec<f32> = a.iter().chain(b.iter()).copied().collect();
        let sa = feature_stats(ColumnData::F32 { values: &a, dim: 1 }, "a").unwrap();
        let sb = feature_stats(ColumnData::F32 { values: &b, dim: 1 }, "b").unwrap();
        let sall = feature_stats(
            ColumnData::F32 {
                values: &all,
                dim: 1,
            },
            "all",
        )
        .unwrap();
        let agg = aggregate_feature(&[&sa, &sb]);
        assert_eq!(agg.count, 30);
        assert_eq!(agg.min, sall.min);
        assert_eq!(agg.max, sall.max);
        assert!((agg.mean[0] - sall.mean[0]).abs() < 1e-4);
        assert!((agg.std[0] - sall.std[0]).abs() < 1e-4);
        // quantiles aggregate as count-weighted means (LeRobot's rule)
        let q =
            (sa.quantile("q50").unwrap()[0] * 10.0 + sb.quantile("q50").unwrap()[0] * 20.0) / 30.0;
        assert!((agg.quantile("q50").unwrap()[0] - q).abs() < 1e-12);
    }
}
