//! Registration metrics (DESIGN §7): rotation error (degrees) and translation error (m) of each
//! estimated view pose against the true one; a view is a success when its rotation error is
//! below [`SUCCESS_ROTATION_DEG`] and its translation error below [`SUCCESS_TRANSLATION_M`].
//!
//! [`RegistrationStats`] aggregates views so that every view counts in every statistic: a
//! view that could not be registered (or whose whole scene failed) is a failure with error
//! 180° / ∞ and enters the medians as such.
//!
//! ```
//! use iternet_core::Pose;
//! use iternet_eval::registration::{PoseError, RegistrationStats};
//! let truth = Pose::translation(0.5, 0.0, 0.0);
//! let mut stats = RegistrationStats::default();
//! stats.add(Some(&Pose::translation(0.52, 0.0, 0.0)), &truth); // 2 cm off: success
//! stats.add(None, &truth); // not registered: 180° / ∞
//! stats.add_failed_views(1); // its scene failed as a whole
//! let s = stats.summary();
//! assert_eq!((s.views, s.registered, s.successes), (3, 1, 1));
//! assert_eq!(s.median_rotation_deg, Some(180.0)); // failures count in the median
//! assert!(PoseError::of(&Pose::translation(0.52, 0.0, 0.0), &truth).success());
//! ```

use iternet_core::Pose;
use iternet_geometry::rigid::pose_error;
use serde::{Deserialize, Serialize};

/// A view is registered successfully below this rotation error (degrees, DESIGN §7).
pub const SUCCESS_ROTATION_DEG: f64 = 5.0;
/// A view is registered successfully below this translation error (metres, DESIGN §7).
pub const SUCCESS_TRANSLATION_M: f64 = 0.1;
/// The rotation error counted for a view without an estimate.
pub const FAILED_ROTATION_DEG: f64 = 180.0;

/// The error of one estimated pose against the truth.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct PoseError {
    /// Angle of `truth⁻¹ · estimate` (degrees).
    pub rotation_deg: f64,
    /// Distance between the translations (m).
    pub translation_m: f64,
}

impl PoseError {
    /// The error of `estimate` against `truth` (both `T_first_from_view`).
    pub fn of(estimate: &Pose, truth: &Pose) -> Self {
        let (rotation_deg, translation_m) = pose_error(estimate, truth);
        PoseError {
            rotation_deg,
            translation_m,
        }
    }

    /// The error counted for a view that has no estimate: 180° and ∞.
    pub const FAILED: PoseError = PoseError {
        rotation_deg: FAILED_ROTATION_DEG,
        translation_m: f64::INFINITY,
    };

    /// The success rule of DESIGN §7: rotation < 5° and translation < 0.1 m.
    pub fn success(&self) -> bool {
        is_success(self.rotation_deg, self.translation_m)
    }
}

/// The success rule of DESIGN §7 on a rotation error (degrees) and translation error (m).
pub fn is_success(rotation_deg: f64, translation_m: f64) -> bool {
    rotation_deg < SUCCESS_ROTATION_DEG && translation_m < SUCCESS_TRANSLATION_M
}

/// Accumulates the views of a registration experiment; every view added counts.
#[derive(Debug, Clone, Default)]
pub struct RegistrationStats {
    rotations: Vec<f64>,
    translations: Vec<f64>,
    registered: usize,
    successes: usize,
}

impl RegistrationStats {
    /// Adds one view: its estimate (`None` when it was not registered) and its true pose.
    /// Returns the error counted for it.
    pub fn add(&mut self, estimate: Option<&Pose>, truth: &Pose) -> PoseError {
        let e = match estimate {
            Some(p) => {
                self.registered += 1;
                PoseError::of(p, truth)
            }
            None => PoseError::FAILED,
        };
        self.add_error(e);
        e
    }

    fn add_error(&mut self, e: PoseError) {
        if e.success() {
            self.successes += 1;
        }
        self.rotations.push(e.rotation_deg);
        self.translations.push(e.translation_m);
    }

    /// Adds `n` views that have no estimate because registration failed for their whole scene.
    pub fn add_failed_views(&mut self, n: usize) {
        for _ in 0..n {
            self.add_error(PoseError::FAILED);
        }
    }

    /// Views added so far.
    pub fn views(&self) -> usize {
        self.rotations.len()
    }

    /// The statistics over every view added.
    pub fn summary(&self) -> RegistrationSummary {
        let views = self.views();
        RegistrationSummary {
            views,
            registered: self.registered,
            successes: self.successes,
            success_rate: (views > 0).then(|| 100.0 * self.successes as f64 / views as f64),
            median_rotation_deg: median(&self.rotations),
            median_translation_m: median(&self.translations),
        }
    }
}

/// Registration statistics over a set of views.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct RegistrationSummary {
    /// Every view that should have been registered (views after the first of each scene).
    pub views: usize,
    /// Views that got a pose estimate.
    pub registered: usize,
    /// Views with rotation < 5° and translation < 0.1 m.
    pub successes: usize,
    /// Percent of `views` that succeeded; `None` without views.
    pub success_rate: Option<f64>,
    /// Median over all `views` (unregistered ones count as 180°); `None` without views.
    pub median_rotation_deg: Option<f64>,
    /// Median over all `views` (unregistered ones count as ∞, which JSON writes as `null`);
    /// `None` without views.
    pub median_translation_m: Option<f64>,
}

pub use iternet_geometry::median;

/// Formats an optional value for a table: `—` when absent, `∞` when infinite.
pub fn fmt_opt(v: Option<f64>, decimals: usize) -> String {
    match v {
        None => "—".into(),
        Some(x) if x.is_infinite() => "∞".into(),
        Some(x) => format!("{x:.decimals$}"),
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn success_rule_is_strict_at_the_thresholds() {
        assert!(is_success(4.99, 0.099));
        assert!(!is_success(5.0, 0.05));
        assert!(!is_success(1.0, 0.1));
        assert!(!PoseError::FAILED.success());
    }

    #[test]
    fn failed_views_count_in_every_statistic() {
        let truth = Pose::translation(1.0, 0.0, 0.0);
        let mut s = RegistrationStats::default();
        s.add(Some(&truth), &truth);
        s.add(Some(&truth), &truth);
        s.add_failed_views(3);
        let r = s.summary();
        assert_eq!((r.views, r.registered, r.successes), (5, 2, 2));
        assert_eq!(r.success_rate, Some(40.0));
        // 3 of 5 failed: the medians are the failure values, not those of the 2 successes.
        assert_eq!(r.median_rotation_deg, Some(180.0));
        assert_eq!(r.median_translation_m, Some(f64::INFINITY));
    }

    #[test]
    fn no_views_is_no_value_not_zero() {
        let r = RegistrationStats::default().summary();
        assert_eq!(r.views, 0);
        assert_eq!(r.success_rate, None);
        assert_eq!(r.median_rotation_deg, None);
        assert_eq!(fmt_opt(r.median_rotation_deg, 2), "—");
        assert_eq!(fmt_opt(Some(f64::INFINITY), 2), "∞");
        assert_eq!(fmt_opt(Some(1.234), 2), "1.23");
    }
}
