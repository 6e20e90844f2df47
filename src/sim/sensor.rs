//! Image formation after the optics: laser speckle, lens blur, shot and read noise,
//! quantisation and saturation, 8/16-bit output. Deterministic for a seed.

use crate::base::FrameImage;
use image::{GrayImage, ImageBuffer, Luma};
use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;
use rand_distr::{Distribution, StandardNormal};

/// SplitMix64 mixing step: a fast, well-spread 64-bit hash.
pub fn mix64(mut x: u64) -> u64 {
    x = x.wrapping_add(0x9E37_79B9_7F4A_7C15);
    x = (x ^ (x >> 30)).wrapping_mul(0xBF58_476D_1CE4_E5B9);
    x = (x ^ (x >> 27)).wrapping_mul(0x94D0_49BB_1331_11EB);
    x ^ (x >> 31)
}

/// Hash of several words.
pub fn hash_words(words: &[u64]) -> u64 {
    words
        .iter()
        .fold(0x005E_ED0F_7A5E_u64, |h, &w| mix64(h ^ mix64(w)))
}

fn unit_f64(h: u64) -> f64 {
    ((h >> 11) as f64 + 0.5) * (1.0 / (1u64 << 53) as f64)
}

/// Subjective laser speckle on the image plane: a complex Gaussian field low-passed to grains
/// of `grain_px` (FWHM of the intensity autocorrelation), mixed to contrast `contrast`
/// (std / mean of the multiplier, mean 1). A pure function of (seed, pixel).
#[derive(Debug, Clone, Copy)]
pub struct Speckle {
    seed: u64,
    contrast: f64,
    /// Kernel radius, pixels (2 to 4: about 2.8 kernel sigmas).
    radius: i64,
    weights: [f64; 81],
    norm: f64,
}

impl Speckle {
    /// A speckle pattern; the seed should encode the geometry (same geometry, same speckle).
    pub fn new(seed: u64, contrast: f64, grain_px: f64) -> Speckle {
        // Field correlation exp(-r^2 / (4 s^2)); intensity correlation exp(-r^2 / (2 s^2)),
        // whose FWHM is 2.355 s.
        let s = (grain_px / 2.355).max(0.3);
        let radius = ((2.8 * s).ceil() as i64).clamp(2, 4);
        let side = (2 * radius + 1) as usize;
        let mut weights = [0.0; 81];
        let mut norm = 0.0;
        for j in 0..side {
            for i in 0..side {
                let (x, y) = (i as f64 - radius as f64, j as f64 - radius as f64);
                let w = (-(x * x + y * y) / (2.0 * s * s)).exp();
                weights[j * side + i] = w;
                norm += w * w;
            }
        }
        Speckle {
            seed,
            contrast,
            radius,
            weights,
            norm,
        }
    }

    fn phasor(&self, x: i64, y: i64) -> (f64, f64) {
        let h1 = hash_words(&[self.seed, x as u64, y as u64]);
        let h2 = mix64(h1);
        // Box-Muller: a unit-variance complex Gaussian (variance 1/2 per component).
        let r = (-unit_f64(h1).ln()).sqrt();
        let a = 2.0 * std::f64::consts::PI * unit_f64(h2);
        (r * a.cos(), r * a.sin())
    }

    /// Speckle multiplier at pixel (u, v): mean 1, std `contrast`.
    pub fn at(&self, u: i64, v: i64) -> f64 {
        if self.contrast <= 0.0 {
            return 1.0;
        }
        let (mut re, mut im) = (0.0, 0.0);
        let r = self.radius;
        let side = (2 * r + 1) as usize;
        for j in 0..side {
            for i in 0..side {
                let w = self.weights[j * side + i];
                let (a, b) = self.phasor(u + i as i64 - r, v + j as i64 - r);
                re += w * a;
                im += w * b;
            }
        }
        let intensity = (re * re + im * im) / self.norm; // exponential, mean 1, contrast 1
        1.0 - self.contrast + self.contrast * intensity
    }
}

/// Separable Gaussian blur of a row-major image in place (lens blur), `sigma_px` > 0.
pub fn gaussian_blur(img: &mut [f32], width: usize, height: usize, sigma_px: f64) {
    if sigma_px <= 0.0 || width == 0 || height == 0 {
        return;
    }
    let r = (3.0 * sigma_px).ceil() as isize;
    let mut k: Vec<f32> = (-r..=r)
        .map(|i| (-(i * i) as f64 / (2.0 * sigma_px * sigma_px)).exp() as f32)
        .collect();
    let s: f32 = k.iter().sum();
    k.iter_mut().for_each(|x| *x /= s);
    let mut tmp = vec![0f32; img.len()];
    let clamp = |x: isize, n: usize| x.clamp(0, n as isize - 1) as usize;
    for y in 0..height {
        let row = &img[y * width..(y + 1) * width];
        let out = &mut tmp[y * width..(y + 1) * width];
        for x in 0..width {
            let mut acc = 0f32;
            for (i, kv) in k.iter().enumerate() {
                acc += kv * row[clamp(x as isize + i as isize - r, width)];
            }
            out[x] = acc;
        }
    }
    for y in 0..height {
        for x in 0..width {
            let mut acc = 0f32;
            for (i, kv) in k.iter().enumerate() {
                acc += kv * tmp[clamp(y as isize + i as isize - r, height) * width + x];
            }
            img[y * width + x] = acc;
        }
    }
}

/// Gaussian blur whose 1-sigma varies over the image (`sigma_px`, one per pixel, row-major):
/// the image blurred at a ladder of sigmas (ratio 1.2 or 0.07 px apart) and each pixel
/// interpolated between the two rungs around its own sigma.
pub fn variable_gaussian_blur(img: &mut [f32], width: usize, height: usize, sigma_px: &[f32]) {
    let n = width * height;
    if n == 0 || sigma_px.len() != n || img.len() != n {
        return;
    }
    let (lo, hi) = sigma_px
        .iter()
        .fold((f32::INFINITY, 0f32), |(a, b), &s| (a.min(s), b.max(s)));
    if hi - lo < 0.02 {
        gaussian_blur(img, width, height, 0.5 * (lo + hi) as f64);
        return;
    }
    let mut levels = vec![lo.max(0.0) as f64];
    while let Some(&last) = levels.last() {
        if last >= hi as f64 {
            break;
        }
        levels.push((last * 1.2).max(last + 0.07));
    }
    let src = img.to_vec();
    let mut prev: Vec<f32> = Vec::new();
    for (k, &level) in levels.iter().enumerate() {
        let mut b = src.clone();
        gaussian_blur(&mut b, width, height, level);
        for i in 0..n {
            let s = sigma_px[i] as f64;
            if k == 0 {
                if s <= level {
                    img[i] = b[i];
                }
            } else {
                let l0 = levels[k - 1];
                if s > l0 && s <= level {
                    let t = ((s - l0) / (level - l0)) as f32;
                    img[i] = prev[i] * (1.0 - t) + b[i] * t;
                }
            }
        }
        prev = b;
    }
}

/// Sensor noise and output settings.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct SensorModel {
    /// Significant bits of the output (8 or 12; 12 is stored in 16-bit frames).
    pub bit_depth: u8,
    /// Read noise, 1-sigma, DN of the output depth.
    pub read_noise_dn: f64,
    /// Photon shot noise on or off.
    pub shot_noise: bool,
    /// Full-well capacity at the top of the output range, electrons.
    pub full_well_e: f64,
}

impl SensorModel {
    /// Largest output value, DN.
    pub fn max_dn(&self) -> f64 {
        ((1u32 << self.bit_depth) - 1) as f64
    }

    /// Adds shot and read noise to a signal image (DN), quantises and saturates it.
    /// Noise rows are seeded from (`seed`, row), so the result does not depend on threading.
    pub fn expose(&self, signal_dn: &[f32], width: u32, height: u32, seed: u64) -> FrameImage {
        let max = self.max_dn();
        let e_per_dn = self.full_well_e / max;
        let mut out = vec![0u16; signal_dn.len()];
        for (y, row) in out.chunks_mut(width as usize).enumerate() {
            let mut rng = ChaCha8Rng::seed_from_u64(hash_words(&[seed, y as u64, 0x401]));
            let src = &signal_dn[y * width as usize..(y + 1) * width as usize];
            for (o, &s) in row.iter_mut().zip(src) {
                let s = s.max(0.0) as f64;
                let mut var = self.read_noise_dn * self.read_noise_dn;
                if self.shot_noise {
                    var += s / e_per_dn;
                }
                let n: f64 = if var > 0.0 {
                    let z: f64 = StandardNormal.sample(&mut rng);
                    z * var.sqrt()
                } else {
                    0.0
                };
                *o = (s + n).round().clamp(0.0, max) as u16;
            }
        }
        if self.bit_depth <= 8 {
            let raw: Vec<u8> = out.iter().map(|&v| v as u8).collect();
            FrameImage::Mono8(
                GrayImage::from_raw(width, height, raw)
                    .unwrap_or_else(|| GrayImage::new(width, height)),
            )
        } else {
            FrameImage::Mono16(
                ImageBuffer::<Luma<u16>, Vec<u16>>::from_raw(width, height, out)
                    .unwrap_or_else(|| ImageBuffer::new(width, height)),
            )
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn speckle_has_the_requested_contrast_and_grain() {
        let sp = Speckle::new(7, 0.25, 1.5);
        let n = 200;
        let vals: Vec<f64> = (0..n * n)
            .map(|i| sp.at((i % n) as i64, (i / n) as i64))
            .collect();
        let mean = vals.iter().sum::<f64>() / vals.len() as f64;
        let var = vals.iter().map(|v| (v - mean).powi(2)).sum::<f64>() / vals.len() as f64;
        let c = var.sqrt() / mean;
        assert!((mean - 1.0).abs() < 0.02, "mean {mean}");
        assert!((c - 0.25).abs() < 0.03, "contrast {c}");
        // Autocorrelation at 1 px lag: exp(-1 / (2 s^2)) with s = 1.5 / 2.355.
        let lag = |d: usize| {
            let mut acc = 0.0;
            let mut cnt = 0.0;
            for y in 0..n {
                for x in 0..n - d {
                    acc += (vals[y * n + x] - mean) * (vals[y * n + x + d] - mean);
                    cnt += 1.0;
                }
            }
            acc / cnt / var
        };
        let s: f64 = 1.5 / 2.355;
        let expect = (-1.0 / (2.0 * s * s)).exp();
        assert!(
            (lag(1) - expect).abs() < 0.08,
            "lag1 {} vs {expect}",
            lag(1)
        );
        assert!(lag(4).abs() < 0.08, "lag4 {}", lag(4));
        // Deterministic: the same seed gives the same field.
        assert_eq!(Speckle::new(7, 0.25, 1.5).at(13, 17), sp.at(13, 17));
        assert_ne!(Speckle::new(8, 0.25, 1.5).at(13, 17), sp.at(13, 17));
    }

    #[test]
    fn variable_blur_matches_the_uniform_blur_where_sigma_is_uniform() {
        let (w, h) = (64usize, 32usize);
        let mut img = vec![0f32; w * h];
        img[16 * w + 16] = 100.0;
        img[16 * w + 48] = 100.0;
        // Left half sigma 0.5, right half 1.5.
        let sigma: Vec<f32> = (0..w * h)
            .map(|i| if i % w < 32 { 0.5 } else { 1.5 })
            .collect();
        let mut var = img.clone();
        variable_gaussian_blur(&mut var, w, h, &sigma);
        for (centre, s) in [(16usize, 0.5), (48usize, 1.5)] {
            let mut uni = img.clone();
            gaussian_blur(&mut uni, w, h, s);
            for x in centre - 4..centre + 4 {
                let i = 16 * w + x;
                // Between two rungs of the ladder the blur is their mix: within 3 %.
                assert!(
                    (var[i] - uni[i]).abs() < 0.03 * uni[i].abs() + 1e-3,
                    "x {x}: {} vs {}",
                    var[i],
                    uni[i]
                );
            }
        }
        // The wider blur spreads the same energy: a lower peak.
        assert!(var[16 * w + 48] < 0.5 * var[16 * w + 16]);
    }

    #[test]
    fn exposure_saturates_quantises_and_adds_noise_of_the_set_size() {
        let m = SensorModel {
            bit_depth: 8,
            read_noise_dn: 2.0,
            shot_noise: false,
            full_well_e: 10000.0,
        };
        let w = 256u32;
        let sig = vec![100.0f32; (w * w) as usize];
        let img = m.expose(&sig, w, w, 1);
        let v = img.to_f32();
        let mean = v.iter().sum::<f32>() / v.len() as f32;
        let sd = (v.iter().map(|x| (x - mean).powi(2)).sum::<f32>() / v.len() as f32).sqrt();
        assert!(
            (mean - 100.0).abs() < 0.1 && (sd - 2.0).abs() < 0.1,
            "{mean} {sd}"
        );
        let quiet = SensorModel {
            read_noise_dn: 0.0,
            ..m
        };
        let hot = quiet.expose(&[400.0, -5.0], 2, 1, 1).to_f32();
        assert_eq!(hot, vec![255.0, 0.0]);
        let m16 = SensorModel {
            bit_depth: 12,
            read_noise_dn: 0.0,
            ..m
        };
        let img16 = m16.expose(&[5000.0, 1234.4], 2, 1, 1);
        assert!(img16.is_16bit());
        assert_eq!(img16.to_f32(), vec![4095.0, 1234.0]);
    }
}
