//! Camera-aware metric depth: the canonical-camera "label transform" of Metric3D (Yin et al.,
//! ICCV 2023, §3.2).
//!
//! A monocular network judges distance from apparent size, and apparent size grows with the
//! focal length: the same room photographed with a 40° lens looks 1.5× closer than with a 60°
//! one. DepthNet therefore predicts the depth that a *canonical* camera would see — the scene
//! scaled so that it looks as it does in the photo, but taken with the canonical focal length
//! — and the metric depth is that prediction times `f / f_c`, where `f` is the photo's focal
//! length in pixels of the network input and `f_c` the canonical one. Training applies the
//! inverse to the targets (`d_c = d · f_c / f`), so frames of any field of view teach the same
//! thing; a crop-and-zoom augmentation of scale `s` multiplies `f` by `s` and needs no other
//! depth change.
//!
//! The network input is the photo stretched to the preset's size, so horizontal and vertical
//! focal lengths scale differently when the photo's aspect ratio differs from the input's; the
//! focal used is their geometric mean in input pixels, and the canonical camera is a 4:3 photo
//! of the canonical horizontal field of view stretched the same way (so every 4:3 photo of that
//! field of view has factor 1 on every preset, as all models trained before this existed
//! assumed).

use iternet_core::Intrinsics;

/// The canonical horizontal field of view of every model this project trains, and the one
/// every model file without a recorded canonical camera was trained at (the generator's fixed
/// 60° before randomised fields of view).
pub const CANONICAL_HFOV_DEG: f64 = 60.0;

/// The canonical camera of a model: a 4:3 photo with square pixels and this horizontal field of
/// view.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct CanonicalCamera {
    pub hfov_deg: f64,
}

impl Default for CanonicalCamera {
    fn default() -> Self {
        CanonicalCamera {
            hfov_deg: CANONICAL_HFOV_DEG,
        }
    }
}

impl CanonicalCamera {
    /// A canonical camera of `hfov_deg`; outside (10°, 170°) it is an error message.
    pub fn new(hfov_deg: f64) -> Result<Self, String> {
        if !(hfov_deg > 10.0 && hfov_deg < 170.0) {
            return Err(format!(
                "canonical field of view {hfov_deg}° is outside (10°, 170°)"
            ));
        }
        Ok(CanonicalCamera { hfov_deg })
    }

    /// The canonical focal length in pixels of a network input of `[height, width]`: the
    /// geometric mean of the canonical 4:3 photo's focal lengths after stretching to the input.
    pub fn focal_px(&self, input: [usize; 2]) -> f64 {
        let [h, w] = input;
        let t = (self.hfov_deg.to_radians() / 2.0).tan();
        let fx = w as f64 / 2.0 / t;
        let fy = h as f64 / 2.0 / (0.75 * t);
        (fx * fy).sqrt()
    }

    /// `f / f_c`: the factor that turns canonical depth into metric depth for a photo with
    /// `intrinsics` (at any size) fed to a network input of `[height, width]`.
    pub fn metric_factor(&self, intrinsics: &Intrinsics, input: [usize; 2]) -> f32 {
        let [h, w] = input;
        let fx = intrinsics.fx * w as f64 / intrinsics.width.max(1) as f64;
        let fy = intrinsics.fy * h as f64 / intrinsics.height.max(1) as f64;
        ((fx * fy).sqrt() / self.focal_px(input)) as f32
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_canonical_camera_has_factor_one() {
        let c = CanonicalCamera::default();
        let k = Intrinsics::from_horizontal_fov(640, 480, 60f64.to_radians());
        assert!((c.metric_factor(&k, [96, 128]) - 1.0).abs() < 1e-6);
        // Resizing the photo changes nothing: the input is resized anyway.
        let small = k.scaled_to(320, 240);
        assert!((c.metric_factor(&small, [96, 128]) - 1.0).abs() < 1e-6);
    }

    #[test]
    fn a_longer_lens_scales_depth_up_by_the_focal_ratio() {
        let c = CanonicalCamera::default();
        let k = Intrinsics::from_horizontal_fov(640, 480, 40f64.to_radians());
        let expected = (30f64.to_radians().tan() / 20f64.to_radians().tan()) as f32;
        assert!((c.metric_factor(&k, [96, 128]) - expected).abs() < 1e-5);
        // A centred crop of half the width and height doubles the focal in input pixels.
        let crop = Intrinsics {
            cx: k.cx - 160.0,
            cy: k.cy - 120.0,
            width: 320,
            height: 240,
            ..k
        };
        assert!((c.metric_factor(&crop, [96, 128]) - 2.0 * expected).abs() < 1e-5);
    }

    #[test]
    fn redwood_intrinsics_give_the_expected_factor() {
        // PrimeSense fx = fy = 525 at 640×480: 105 px at 128 wide vs the canonical 110.85.
        let k = Intrinsics::primesense();
        let f = CanonicalCamera::default().metric_factor(&k, [96, 128]);
        assert!((f - 105.0 / 110.851).abs() < 1e-4, "{f}");
        // Any input shape: a 4:3 photo of the canonical field of view has factor 1.
        let k60 = Intrinsics::from_horizontal_fov(640, 480, 60f64.to_radians());
        for input in [[32, 32], [256, 320], [424, 424]] {
            let f = CanonicalCamera::default().metric_factor(&k60, input);
            assert!((f - 1.0).abs() < 1e-6, "{input:?}: {f}");
        }
        assert!(CanonicalCamera::new(5.0).is_err());
        assert!(CanonicalCamera::new(f64::NAN).is_err());
    }
}
