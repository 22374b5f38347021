//! Procedural textures (DESIGN §3): wood grain, tiles, parquet, fabric weave, wallpaper, in
//! linear RGB, evaluated at a point in the object's local frame with its normal (tri-planar
//! projection onto the plane most facing the normal).

use crate::scene::V3;

/// A procedural albedo pattern. Colours are linear RGB in [0, 1].
#[derive(Debug, Clone, PartialEq)]
pub enum Texture {
    Solid([f32; 3]),
    /// Concentric growth rings with noise; `scale` = ring spacing (m).
    Wood {
        light: [f32; 3],
        dark: [f32; 3],
        scale: f32,
    },
    /// Square tiles of side `size` with grout lines.
    Tiles {
        tile: [f32; 3],
        grout: [f32; 3],
        size: f32,
    },
    /// Staggered planks of `width` × 4·`width` with per-plank tint.
    Parquet {
        light: [f32; 3],
        dark: [f32; 3],
        width: f32,
    },
    /// Fine weave with slight noise.
    Fabric {
        color: [f32; 3],
        period: f32,
    },
    /// Vertical stripes of `width` alternating two colours.
    Wallpaper {
        a: [f32; 3],
        b: [f32; 3],
        width: f32,
    },
}

fn hash3(x: i32, y: i32, z: i32) -> f32 {
    let mut h = (x as u32).wrapping_mul(0x8da6_b343)
        ^ (y as u32).wrapping_mul(0xd816_3841)
        ^ (z as u32).wrapping_mul(0xcb1a_b31f);
    h ^= h >> 13;
    h = h.wrapping_mul(0x5bd1_e995);
    h ^= h >> 15;
    (h & 0x00ff_ffff) as f32 / 16_777_216.0
}

/// Smooth value noise in [0, 1].
pub fn value_noise(p: V3) -> f32 {
    let (xi, yi, zi) = (p.x.floor(), p.y.floor(), p.z.floor());
    let (fx, fy, fz) = (p.x - xi, p.y - yi, p.z - zi);
    let s = |t: f32| t * t * (3.0 - 2.0 * t);
    let (sx, sy, sz) = (s(fx), s(fy), s(fz));
    let (x, y, z) = (xi as i32, yi as i32, zi as i32);
    let lerp = |a: f32, b: f32, t: f32| a + (b - a) * t;
    let c = |dx, dy, dz| hash3(x + dx, y + dy, z + dz);
    lerp(
        lerp(
            lerp(c(0, 0, 0), c(1, 0, 0), sx),
            lerp(c(0, 1, 0), c(1, 1, 0), sx),
            sy,
        ),
        lerp(
            lerp(c(0, 0, 1), c(1, 0, 1), sx),
            lerp(c(0, 1, 1), c(1, 1, 1), sx),
            sy,
        ),
        sz,
    )
}

fn mix(a: [f32; 3], b: [f32; 3], t: f32) -> [f32; 3] {
    [
        a[0] + (b[0] - a[0]) * t,
        a[1] + (b[1] - a[1]) * t,
        a[2] + (b[2] - a[2]) * t,
    ]
}

impl Texture {
    /// The mean colour of the pattern (used for flat exports and the plain-diffuse scene).
    pub fn mean(&self) -> [f32; 3] {
        let avg = |a: &[f32; 3], b: &[f32; 3]| [0, 1, 2].map(|i| 0.5 * (a[i] + b[i]));
        match self {
            Texture::Solid(c) => *c,
            Texture::Wood { light, dark, .. } | Texture::Parquet { light, dark, .. } => {
                avg(light, dark)
            }
            Texture::Tiles { tile, .. } => *tile,
            Texture::Fabric { color, .. } => *color,
            Texture::Wallpaper { a, b, .. } => avg(a, b),
        }
    }

    /// Albedo at local point `p` with local normal `n`.
    pub fn eval(&self, p: V3, n: V3) -> [f32; 3] {
        // Planar coordinates on the plane most facing the normal.
        let (s, t) = if n.z.abs() >= n.x.abs() && n.z.abs() >= n.y.abs() {
            (p.x, p.y)
        } else if n.x.abs() >= n.y.abs() {
            (p.y, p.z)
        } else {
            (p.x, p.z)
        };
        match self {
            Texture::Solid(c) => *c,
            Texture::Wood { light, dark, scale } => {
                let r = (p.y * p.y + p.z * p.z).sqrt() + 0.4 * value_noise(p * 3.0);
                let ring = (r / scale).fract();
                let fine = 0.15 * value_noise(V3::new(p.x * 40.0, p.y * 2.0, p.z * 2.0));
                mix(*light, *dark, (ring.powf(3.0) + fine).clamp(0.0, 1.0))
            }
            Texture::Tiles { tile, grout, size } => {
                let (u, v) = ((s / size).fract().abs(), (t / size).fract().abs());
                let g = 0.04;
                if u < g || v < g {
                    *grout
                } else {
                    let cell = hash3((s / size).floor() as i32, (t / size).floor() as i32, 7);
                    mix(
                        *tile,
                        [tile[0] * 0.85, tile[1] * 0.85, tile[2] * 0.85],
                        cell,
                    )
                }
            }
            Texture::Parquet { light, dark, width } => {
                let row = (t / width).floor();
                let offset = if (row as i32) % 2 == 0 {
                    0.0
                } else {
                    2.0 * width
                };
                let plank = ((s + offset) / (4.0 * width)).floor();
                let tint = hash3(plank as i32, row as i32, 3);
                let grain = 0.2 * value_noise(V3::new(s * 30.0, t * 300.0, plank));
                let edge =
                    ((s + offset) / (4.0 * width)).fract() < 0.01 || (t / width).fract() < 0.03;
                let c = mix(*light, *dark, (tint * 0.8 + grain).clamp(0.0, 1.0));
                if edge { mix(c, *dark, 0.6) } else { c }
            }
            Texture::Fabric { color, period } => {
                let wx = ((s / period) * std::f32::consts::TAU).sin();
                let wy = ((t / period) * std::f32::consts::TAU).sin();
                let k = 0.9 + 0.06 * (wx * wy) + 0.08 * value_noise(p * 25.0);
                [color[0] * k, color[1] * k, color[2] * k]
            }
            Texture::Wallpaper { a, b, width } => {
                let stripe = ((s + t * 0.0) / width).floor() as i32;
                let base = if stripe.rem_euclid(2) == 0 { *a } else { *b };
                let k = 0.96 + 0.04 * value_noise(p * 8.0);
                [base[0] * k, base[1] * k, base[2] * k]
            }
        }
    }
}

/// sRGB (0..1) → linear.
pub fn srgb_to_linear(c: f32) -> f32 {
    if c <= 0.04045 {
        c / 12.92
    } else {
        ((c + 0.055) / 1.055).powf(2.4)
    }
}

/// Linear → sRGB (0..1).
pub fn linear_to_srgb(c: f32) -> f32 {
    let c = c.clamp(0.0, 1.0);
    if c <= 0.003_130_8 {
        12.92 * c
    } else {
        1.055 * c.powf(1.0 / 2.4) - 0.055
    }
}

/// An 8-bit sRGB colour as linear RGB.
pub fn rgb8(r: u8, g: u8, b: u8) -> [f32; 3] {
    [
        srgb_to_linear(r as f32 / 255.0),
        srgb_to_linear(g as f32 / 255.0),
        srgb_to_linear(b as f32 / 255.0),
    ]
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn textures_stay_in_range_and_vary() {
        let textures = [
            Texture::Wood {
                light: rgb8(200, 150, 100),
                dark: rgb8(120, 70, 40),
                scale: 0.02,
            },
            Texture::Tiles {
                tile: rgb8(230, 230, 230),
                grout: rgb8(90, 90, 90),
                size: 0.3,
            },
            Texture::Parquet {
                light: rgb8(190, 140, 90),
                dark: rgb8(110, 70, 40),
                width: 0.1,
            },
            Texture::Fabric {
                color: rgb8(60, 80, 160),
                period: 0.004,
            },
            Texture::Wallpaper {
                a: rgb8(220, 210, 190),
                b: rgb8(200, 190, 170),
                width: 0.1,
            },
        ];
        for t in &textures {
            let mut values = Vec::new();
            for i in 0..200 {
                let p = V3::new(i as f32 * 0.013, i as f32 * 0.007, i as f32 * 0.011);
                let c = t.eval(p, V3::z());
                assert!(
                    c.iter().all(|&x| (0.0..=1.0).contains(&x)),
                    "{t:?} gave {c:?}"
                );
                values.push(c[0] + c[1] + c[2]);
            }
            let min = values.iter().cloned().fold(f32::INFINITY, f32::min);
            let max = values.iter().cloned().fold(0.0, f32::max);
            assert!((max - min) / max > 0.03, "{t:?} is flat");
        }
        assert!((linear_to_srgb(srgb_to_linear(0.5)) - 0.5).abs() < 1e-5);
    }
}
