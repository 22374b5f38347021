//! Scene geometry: planar convex patches (the unit of both rendering and ground-truth
//! sampling), materials and object instances.

use crate::texture::Texture;
use nalgebra::{Point3, Vector3};

pub type V3 = Vector3<f32>;
pub type P3 = Point3<f32>;

/// A surface material: a Lambertian base with a procedural texture, an optional glossy
/// (GGX microfacet, Schlick Fresnel, F0 = 0.04) coat, and optional emission (one-sided, on the
/// side the patch normal points to).
#[derive(Debug, Clone, PartialEq)]
pub struct Material {
    pub name: String,
    pub texture: Texture,
    /// GGX roughness α in (0, 1]; `None` = purely diffuse.
    pub gloss: Option<f32>,
    /// Emitted radiance (linear RGB); zero for non-emitters.
    pub emission: [f32; 3],
}

impl Material {
    pub fn is_emissive(&self) -> bool {
        self.emission.iter().any(|&e| e > 0.0)
    }
}

/// An object instance: everything with one instance id, one NYU-40 class and one local frame
/// (used for texture coordinates).
#[derive(Debug, Clone, PartialEq)]
pub struct Instance {
    pub id: u32,
    pub class: u8,
    pub origin: P3,
    pub yaw: f32,
}

/// A planar convex polygon (3–8 vertices, counter-clockwise seen from the side its normal
/// points to).
#[derive(Debug, Clone, PartialEq)]
pub struct Patch {
    pub vertices: Vec<P3>,
    pub material: u16,
    pub instance: u32,
}

impl Patch {
    /// Unit normal by Newell's method.
    pub fn normal(&self) -> V3 {
        let mut n = V3::zeros();
        for i in 0..self.vertices.len() {
            let a = self.vertices[i];
            let b = self.vertices[(i + 1) % self.vertices.len()];
            n.x += (a.y - b.y) * (a.z + b.z);
            n.y += (a.z - b.z) * (a.x + b.x);
            n.z += (a.x - b.x) * (a.y + b.y);
        }
        n.try_normalize(1e-12).unwrap_or(V3::z())
    }

    /// Area of the polygon.
    pub fn area(&self) -> f32 {
        let v0 = self.vertices[0];
        (1..self.vertices.len() - 1)
            .map(|i| {
                0.5 * (self.vertices[i] - v0)
                    .cross(&(self.vertices[i + 1] - v0))
                    .norm()
            })
            .sum()
    }
}

/// A triangle prepared for intersection (Möller–Trumbore) with its attributes.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Triangle {
    pub v0: P3,
    pub e1: V3,
    pub e2: V3,
    /// Unit geometric normal (e1 × e2 direction).
    pub normal: V3,
    pub material: u16,
    pub instance: u32,
}

impl Triangle {
    pub fn new(a: P3, b: P3, c: P3, material: u16, instance: u32) -> Self {
        let (e1, e2) = (b - a, c - a);
        Triangle {
            v0: a,
            e1,
            e2,
            normal: e1.cross(&e2).try_normalize(1e-20).unwrap_or(V3::z()),
            material,
            instance,
        }
    }
    pub fn area(&self) -> f32 {
        0.5 * self.e1.cross(&self.e2).norm()
    }
    pub fn centroid(&self) -> P3 {
        self.v0 + (self.e1 + self.e2) / 3.0
    }
    pub fn vertices(&self) -> [P3; 3] {
        [self.v0, self.v0 + self.e1, self.v0 + self.e2]
    }
}

/// A renderable scene: patches (with their fan triangulation), materials and instances.
#[derive(Debug, Clone, Default)]
pub struct SceneGeometry {
    pub patches: Vec<Patch>,
    pub materials: Vec<Material>,
    pub instances: Vec<Instance>,
}

impl SceneGeometry {
    /// Adds a material and returns its index.
    pub fn add_material(&mut self, m: Material) -> u16 {
        self.materials.push(m);
        (self.materials.len() - 1) as u16
    }

    /// Adds an instance and returns its id (ids start at 1; 0 = nothing).
    pub fn add_instance(&mut self, class: u8, origin: P3, yaw: f32) -> u32 {
        let id = self.instances.len() as u32 + 1;
        self.instances.push(Instance {
            id,
            class,
            origin,
            yaw,
        });
        id
    }

    /// The instance with id `id` (≥ 1).
    pub fn instance(&self, id: u32) -> &Instance {
        &self.instances[id as usize - 1]
    }

    /// Fan triangulation of every patch.
    pub fn triangles(&self) -> Vec<Triangle> {
        let mut out = Vec::with_capacity(self.patches.len() * 2);
        for p in &self.patches {
            for i in 1..p.vertices.len() - 1 {
                out.push(Triangle::new(
                    p.vertices[0],
                    p.vertices[i],
                    p.vertices[i + 1],
                    p.material,
                    p.instance,
                ));
            }
        }
        out
    }

    /// A quad patch `origin, origin + u, origin + u + v, origin + v` (normal = u × v).
    pub fn quad(&mut self, origin: P3, u: V3, v: V3, material: u16, instance: u32) {
        self.patches.push(Patch {
            vertices: vec![origin, origin + u, origin + u + v, origin + v],
            material,
            instance,
        });
    }

    /// An axis-aligned (in its own frame) box: centre, half extents, yaw about world z. All
    /// six faces point outwards.
    pub fn cuboid(&mut self, center: P3, half: V3, yaw: f32, material: u16, instance: u32) {
        let (s, c) = yaw.sin_cos();
        let ax = V3::new(c, s, 0.0) * half.x;
        let ay = V3::new(-s, c, 0.0) * half.y;
        let az = V3::new(0.0, 0.0, half.z);
        let corner = |sx: f32, sy: f32, sz: f32| center + ax * sx + ay * sy + az * sz;
        let faces = [
            // +x, −x, +y, −y, +z, −z faces: origin corner and the two edge vectors (u × v outwards).
            (corner(1.0, -1.0, -1.0), ay * 2.0, az * 2.0),
            (corner(-1.0, 1.0, -1.0), -ay * 2.0, az * 2.0),
            (corner(1.0, 1.0, -1.0), -ax * 2.0, az * 2.0),
            (corner(-1.0, -1.0, -1.0), ax * 2.0, az * 2.0),
            (corner(-1.0, -1.0, 1.0), ax * 2.0, ay * 2.0),
            (corner(-1.0, 1.0, -1.0), ax * 2.0, -ay * 2.0),
        ];
        for (o, u, v) in faces {
            self.quad(o, u, v, material, instance);
        }
    }

    /// A vertical prism with a regular `sides`-gon cross-section (a cylinder for
    /// `sides ≥ 8`): axis along world z from `base` up by `height`, outward normals, caps
    /// included unless `open`.
    #[allow(clippy::too_many_arguments)]
    pub fn prism(
        &mut self,
        base: P3,
        radius: f32,
        height: f32,
        sides: usize,
        open: bool,
        material: u16,
        instance: u32,
    ) {
        let ring: Vec<P3> = (0..sides)
            .map(|i| {
                let a = i as f32 / sides as f32 * std::f32::consts::TAU;
                base + V3::new(a.cos() * radius, a.sin() * radius, 0.0)
            })
            .collect();
        let up = V3::new(0.0, 0.0, height);
        for i in 0..sides {
            let (a, b) = (ring[i], ring[(i + 1) % sides]);
            self.quad(a, b - a, up, material, instance);
        }
        if !open {
            self.patches.push(Patch {
                vertices: ring.iter().map(|p| p + up).collect(),
                material,
                instance,
            });
            self.patches.push(Patch {
                vertices: ring.iter().rev().copied().collect(),
                material,
                instance,
            });
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn cuboid_faces_point_outwards() {
        let mut g = SceneGeometry::default();
        let m = g.add_material(Material {
            name: "m".into(),
            texture: Texture::Solid([0.5; 3]),
            gloss: None,
            emission: [0.0; 3],
        });
        let id = g.add_instance(3, P3::origin(), 0.3);
        let c = P3::new(1.0, 2.0, 3.0);
        g.cuboid(c, V3::new(0.5, 0.25, 1.0), 0.3, m, id);
        assert_eq!(g.patches.len(), 6);
        let total: f32 = g.patches.iter().map(|p| p.area()).sum();
        assert!((total - 2.0 * (1.0 * 0.5 + 1.0 * 2.0 + 0.5 * 2.0)).abs() < 1e-4);
        for p in &g.patches {
            let centre = p.vertices.iter().fold(V3::zeros(), |a, v| a + v.coords) / 4.0;
            assert!(p.normal().dot(&(centre - c.coords)) > 0.0);
        }
        g.prism(P3::origin(), 0.2, 1.0, 12, false, m, id);
        for p in &g.patches[6..] {
            let centre =
                p.vertices.iter().fold(V3::zeros(), |a, v| a + v.coords) / p.vertices.len() as f32;
            assert!(p.normal().dot(&(centre - V3::new(0.0, 0.0, 0.5))) > 0.0);
        }
    }
}
