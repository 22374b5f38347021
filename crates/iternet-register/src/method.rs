//! The registration methods of the comparison (DESIGN §6, the paper's Table VI): the paper's
//! joint global + local method and its baselines, each a [`PipelineConfig`] for
//! [`crate::fusion::register_views`].

use crate::fusion::PipelineConfig;
use crate::icp::Method;

/// A named registration method of the comparison.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum MethodSpec {
    /// The full pipeline of `iternet reconstruct` (DESIGN §6b): image features place the views,
    /// every view's depth is corrected by a fitted scale and shift, and the paper's method
    /// ([`MethodSpec::Paper`]) polishes under a guard. It needs the photos and depth maps, so it
    /// runs in `iternet-views::scene::place_and_fuse`; [`MethodSpec::pipeline`] gives its polish
    /// stage.
    Iternet,
    /// 7D global + local per-label stage on the clouds alone (the paper's method, §III-C).
    Paper,
    /// 7D global only.
    GlobalOnly,
    /// Colour without the semantic term.
    NoSemantic,
    /// Point-to-point ICP.
    Icp,
    /// Point-to-plane ICP.
    IcpPlane,
    /// Label-aware, gravity-constrained FPFH + RANSAC alone (no ICP).
    Ransac,
}

impl MethodSpec {
    /// Every method, in the order of the comparison tables.
    pub const ALL: [MethodSpec; 7] = [
        MethodSpec::Iternet,
        MethodSpec::Paper,
        MethodSpec::GlobalOnly,
        MethodSpec::NoSemantic,
        MethodSpec::Icp,
        MethodSpec::IcpPlane,
        MethodSpec::Ransac,
    ];

    /// The method's name on the command line and in tables.
    pub fn name(self) -> &'static str {
        match self {
            MethodSpec::Iternet => "iternet",
            MethodSpec::Paper => "paper",
            MethodSpec::GlobalOnly => "global-only",
            MethodSpec::NoSemantic => "no-semantic",
            MethodSpec::Icp => "icp",
            MethodSpec::IcpPlane => "icp-plane",
            MethodSpec::Ransac => "ransac",
        }
    }

    /// The method named `s` (one of [`MethodSpec::name`]).
    pub fn parse(s: &str) -> Option<Self> {
        Self::ALL.iter().copied().find(|m| m.name() == s)
    }

    /// Whether the method places views from image features (it needs photos and depth maps,
    /// not only clouds).
    pub fn uses_features(self) -> bool {
        self == MethodSpec::Iternet
    }

    /// The registration pipeline settings of this method (for [`MethodSpec::Iternet`], those
    /// of its guarded polish stage).
    pub fn pipeline(self) -> PipelineConfig {
        let (method, local) = match self {
            MethodSpec::Iternet | MethodSpec::Paper => (Method::SevenD, true),
            MethodSpec::GlobalOnly => (Method::SevenD, false),
            MethodSpec::NoSemantic => (Method::ColorOnly, false),
            MethodSpec::Icp => (Method::PointToPoint, false),
            MethodSpec::IcpPlane => (Method::PointToPlane, false),
            MethodSpec::Ransac => (Method::SevenD, false),
        };
        // The full method also cleans each view by the plane constraint before fusion.
        let filter = matches!(self, MethodSpec::Iternet | MethodSpec::Paper)
            .then(crate::filter::FilterConfig::default);
        let ransac_only = self == MethodSpec::Ransac;
        PipelineConfig {
            method,
            local,
            filter,
            ransac_only,
            global_init: ransac_only.then(crate::global::GlobalConfig::default),
            ..PipelineConfig::default()
        }
    }
}
