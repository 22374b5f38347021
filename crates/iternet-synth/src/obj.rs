//! Wavefront OBJ + MTL export of a scene (one group per object instance, the NYU-40 class in
//! the material name: `<class>__<material>`), loadable by Blender, Open3D and Mitsuba 3.

use crate::scene::SceneGeometry;
use iternet_core::CoreError;
use iternet_core::atomic::write_atomic;
use iternet_core::labels;
use std::io::Write;
use std::path::Path;

/// Writes `path` (.obj) and the `.mtl` beside it, atomically.
pub fn write_obj(path: &Path, g: &SceneGeometry) -> Result<(), CoreError> {
    let mtl_path = path.with_extension("mtl");
    let mtl_name = mtl_path.file_name().unwrap().to_string_lossy().into_owned();
    let err = |e: std::io::Error| CoreError::Io {
        path: path.to_path_buf(),
        cause: e,
    };
    // Materials: one per (class, material) pair used.
    let mut used = std::collections::BTreeSet::new();
    for p in &g.patches {
        used.insert((g.instance(p.instance).class, p.material));
    }
    let name = |class: u8, m: u16| {
        format!(
            "{}__{}_{m}",
            labels::name(class).replace(' ', "_"),
            g.materials[m as usize].name
        )
    };
    write_atomic(&mtl_path, |w| {
        for &(class, m) in &used {
            let mat = &g.materials[m as usize];
            let c = mat.texture.mean();
            writeln!(w, "newmtl {}", name(class, m)).map_err(err)?;
            writeln!(w, "Kd {:.4} {:.4} {:.4}", c[0], c[1], c[2]).map_err(err)?;
            if let Some(a) = mat.gloss {
                writeln!(w, "Ks 0.04 0.04 0.04\nNs {:.1}", 2.0 / (a * a) - 2.0).map_err(err)?;
            }
            if mat.is_emissive() {
                writeln!(
                    w,
                    "Ke {:.4} {:.4} {:.4}",
                    mat.emission[0], mat.emission[1], mat.emission[2]
                )
                .map_err(err)?;
            }
            writeln!(w).map_err(err)?;
        }
        Ok(())
    })?;
    write_atomic(path, |w| {
        writeln!(
            w,
            "# iternet synthetic room: one group per object, NYU-40 class in the material name"
        )
        .map_err(err)?;
        writeln!(w, "mtllib {mtl_name}").map_err(err)?;
        let mut vcount = 0usize;
        let mut current = (u32::MAX, u16::MAX);
        for p in &g.patches {
            let inst = g.instance(p.instance);
            if (p.instance, p.material) != current {
                if p.instance != current.0 {
                    writeln!(
                        w,
                        "g {}_{}",
                        labels::name(inst.class).replace(' ', "_"),
                        p.instance
                    )
                    .map_err(err)?;
                }
                writeln!(w, "usemtl {}", name(inst.class, p.material)).map_err(err)?;
                current = (p.instance, p.material);
            }
            for v in &p.vertices {
                writeln!(w, "v {} {} {}", v.x, v.y, v.z).map_err(err)?;
            }
            // Fan triangles, as the renderer uses (some loaders skip polygons).
            for k in 1..p.vertices.len() - 1 {
                writeln!(w, "f {} {} {}", vcount + 1, vcount + k + 1, vcount + k + 2)
                    .map_err(err)?;
            }
            vcount += p.vertices.len();
        }
        Ok(())
    })
}

#[cfg(test)]
mod tests {
    #[test]
    fn obj_holds_every_triangle_and_one_group_per_object() {
        let layout = crate::layout::generate(3, crate::layout::RoomType::Office);
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("scene.obj");
        super::write_obj(&path, &layout.geometry).unwrap();
        let text = std::fs::read_to_string(&path).unwrap();
        let faces = text.lines().filter(|l| l.starts_with("f ")).count();
        assert_eq!(faces, layout.geometry.triangles().len());
        let groups: std::collections::BTreeSet<&str> =
            text.lines().filter(|l| l.starts_with("g ")).collect();
        let used: std::collections::BTreeSet<u32> =
            layout.geometry.patches.iter().map(|p| p.instance).collect();
        assert_eq!(groups.len(), used.len());
        let mtl = std::fs::read_to_string(path.with_extension("mtl")).unwrap();
        assert!(mtl.contains("newmtl wall__") && mtl.contains("newmtl floor__"));
        assert!(text.contains("mtllib scene.mtl"));
    }
}
