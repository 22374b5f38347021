//! `iternet cloud`: RGB-D frame → coloured, labelled PLY point cloud (DESIGN §4).

use super::{parse_intrinsics, require_extension};
use anyhow::{Context, Result, bail};
use clap::Args;
use iternet_core::camera::read_trajectory_log;
use iternet_core::io::{self, DepthEncoding};
use iternet_core::ply::{PlyFormat, write_ply};
use iternet_geometry::{
    backproject::backproject, normals::estimate_normals, voxel::voxel_downsample,
};
use nalgebra::Point3;
use std::path::PathBuf;

/// Back-project a depth map with its colour image (and optional NYU-40 labels) into a point
/// cloud: X = (u − cx) Z / fx, Y = (v − cy) Z / fy. With --pose the cloud is moved into the
/// world frame of a trajectory.log (camera-to-world poses, as Redwood / Open3D write them).
#[derive(Args, Debug)]
#[command(
    after_help = "Example (a Redwood frame in the world frame):\n  iternet cloud --rgb ../shared/data/rgbd-frames/redwood/color/00000.jpg \\\n    --depth ../shared/data/rgbd-frames/redwood/depth/00000.png --depth-scale 1000 \\\n    --intrinsics 525,525,319.5,239.5 \\\n    --pose ../shared/data/rgbd-frames/redwood/trajectory.log:0 --voxel 0.01 --out f0.ply"
)]
pub struct CloudArgs {
    /// Colour image (PNG, JPEG, PPM).
    #[arg(long)]
    rgb: PathBuf,
    /// Depth image (16-bit PNG or PGM).
    #[arg(long)]
    depth: PathBuf,
    /// Depth units per metre (1000 = mm, 5000 = TUM), or one of mm, tum, sun, nyu-raw.
    #[arg(long, default_value = "1000")]
    depth_scale: String,
    /// Camera intrinsics fx,fy,cx,cy in pixels (0-based principal point).
    #[arg(long)]
    intrinsics: String,
    /// 8-bit label image of NYU-40 ids (0 = void).
    #[arg(long)]
    labels: Option<PathBuf>,
    /// Camera-to-world pose as FILE:INDEX of a trajectory.log (0-based block index).
    #[arg(long, value_name = "FILE:INDEX")]
    pose: Option<String>,
    /// Voxel size in metres for down-sampling (mean position/colour, majority label).
    #[arg(long)]
    voxel: Option<f64>,
    /// Also estimate normals (16-NN PCA, facing the camera) and write nx ny nz.
    #[arg(long)]
    normals: bool,
    /// Write ASCII PLY instead of binary little endian.
    #[arg(long)]
    ascii: bool,
    /// Output PLY.
    #[arg(long)]
    out: PathBuf,
}

pub fn run(args: CloudArgs) -> Result<()> {
    require_extension(&args.out, &["ply"], "output")?;
    let encoding: DepthEncoding = args.depth_scale.parse().map_err(anyhow::Error::msg)?;
    let rgb = io::read_rgb(&args.rgb)?;
    let depth = io::read_depth_nonempty(&args.depth, encoding)?;
    io::check_same_size(&args.depth, &depth, "the colour image", &rgb)?;
    let labels = match &args.labels {
        Some(p) => {
            let l = io::read_labels(p)?;
            io::check_same_size(p, &l, "the colour image", &rgb)?;
            Some(l)
        }
        None => None,
    };
    let k = parse_intrinsics(&args.intrinsics, rgb.width, rgb.height)?;
    let pose = match &args.pose {
        Some(spec) => {
            let (file, index) = spec
                .rsplit_once(':')
                .with_context(|| format!("--pose '{spec}' must be FILE:INDEX"))?;
            let index: usize = index
                .parse()
                .with_context(|| format!("--pose '{spec}': '{index}' is not an index"))?;
            let poses = read_trajectory_log(std::path::Path::new(file))?;
            if index >= poses.len() {
                bail!(
                    "{file}: pose index {index} out of range (the file holds {} poses)",
                    poses.len()
                );
            }
            Some(poses[index])
        }
        None => None,
    };
    let mut cloud = backproject(&depth, &k, Some(&rgb), labels.as_ref())
        .with_context(|| format!("back-projecting {}", args.depth.display()))?;
    if let Some(size) = args.voxel {
        cloud = voxel_downsample(&cloud, size)?;
    }
    if args.normals {
        cloud.normals = Some(estimate_normals(&cloud, 16, Point3::origin()));
    }
    if let Some(pose) = &pose {
        cloud.transform(pose);
    }
    let format = if args.ascii {
        PlyFormat::Ascii
    } else {
        PlyFormat::BinaryLittleEndian
    };
    write_ply(&args.out, &cloud, format)?;
    tracing::info!("wrote {} points to {}", cloud.len(), args.out.display());
    Ok(())
}
