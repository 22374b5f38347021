//! Procedural room layouts (DESIGN §3): room types (the seven of [`RoomType::STANDARD`] and,
//! on request, long corridors and large open-plan rooms), rectangular and L-shaped footprints,
//! 2.4–3.2 m ceilings, a door and windows cut in the walls, furniture chosen per room type
//! and placed by rules (against walls, in corners, in the middle with clearances; every
//! footprint is subtracted from a free-floor grid so nothing intersects), small objects on
//! supporting surfaces, wall-mounted objects on free wall spans, and lights (ceiling panels,
//! lamps, sky behind windows). Objects are parametric assemblies of boxes and prisms, each
//! labelled with its NYU-40 class. Everything is drawn from one seed.

use crate::scene::{Material, P3, SceneGeometry, V3};
use crate::texture::{Texture, rgb8};
use iternet_core::dataset::{OrientedBox, SceneObject};
use iternet_core::labels;
use iternet_geometry::SplitMix64;
use std::f32::consts::{FRAC_PI_2, PI};

/// The NYU-40 id of a class name, checked at compile time: a misspelt name does not build.
macro_rules! class {
    ($name:literal) => {{
        const ID: u8 = labels::id_const($name);
        ID
    }};
}

/// Optional extras of a room ([`place_extras`]).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
enum Extra {
    Picture,
    Mirror,
    Shelves,
    FloorMat,
    Bag,
    Box,
    /// A free-standing prop (vase, plant pot) on the floor.
    OtherPropFloor,
    Chair,
    OtherFurniture,
    /// A floor lamp (also a light).
    LampFloor,
}

/// Small objects placed on supporting surfaces ([`add_small`]).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
enum Small {
    Lamp,
    Paper,
    Books,
    Box,
    Television,
    Towel,
    OtherProp,
}

impl Small {
    fn class_id(self) -> u8 {
        match self {
            Small::Lamp => class!("lamp"),
            Small::Paper => class!("paper"),
            Small::Books => class!("books"),
            Small::Box => class!("box"),
            Small::Television => class!("television"),
            Small::Towel => class!("towel"),
            Small::OtherProp => class!("otherprop"),
        }
    }
}

/// Room types of the generator.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum RoomType {
    Bedroom,
    LivingRoom,
    DiningRoom,
    Kitchen,
    Office,
    Bathroom,
    Study,
    /// A hallway 1.5–2.6 m wide and 6–12 m long: doors along both walls, cabinets,
    /// shelves and pictures against them, a row of ceiling lights (views down its length
    /// see 5–12 m, like office and hotel corridors).
    Corridor,
    /// A large living + dining (or kitchen) space, 6.5–10 × 5–8 m, sometimes with a study
    /// corner: the far walls of open-plan homes and halls.
    OpenPlan,
}

impl RoomType {
    /// The seven room types of the paper's kind of data; datasets generated without a room
    /// list draw from these (so every recorded seed renders the same rooms as before).
    pub const STANDARD: [RoomType; 7] = [
        RoomType::Bedroom,
        RoomType::LivingRoom,
        RoomType::DiningRoom,
        RoomType::Kitchen,
        RoomType::Office,
        RoomType::Bathroom,
        RoomType::Study,
    ];
    /// Every room type: [`RoomType::STANDARD`], then corridors and open-plan rooms.
    pub const ALL: [RoomType; 9] = {
        let mut all = [RoomType::Corridor; 9];
        let mut i = 0;
        while i < RoomType::STANDARD.len() {
            all[i] = RoomType::STANDARD[i];
            i += 1;
        }
        all[8] = RoomType::OpenPlan;
        all
    };
    /// The room type named `name` (as [`RoomType::name`] writes it).
    pub fn parse(name: &str) -> Option<RoomType> {
        RoomType::ALL.into_iter().find(|r| r.name() == name)
    }
    pub fn name(self) -> &'static str {
        match self {
            RoomType::Bedroom => "bedroom",
            RoomType::LivingRoom => "living_room",
            RoomType::DiningRoom => "dining_room",
            RoomType::Kitchen => "kitchen",
            RoomType::Office => "office",
            RoomType::Bathroom => "bathroom",
            RoomType::Study => "study",
            RoomType::Corridor => "corridor",
            RoomType::OpenPlan => "open_plan",
        }
    }
}

/// A wall: a polygon edge from `a` to `b` with its inward normal and openings.
#[derive(Debug, Clone)]
pub struct Wall {
    pub a: [f32; 2],
    pub b: [f32; 2],
    pub length: f32,
    /// Unit direction a → b.
    pub dir: [f32; 2],
    /// Unit inward normal.
    pub inward: [f32; 2],
    /// Window holes `(s0, s1, z0, z1)` in wall coordinates.
    pub windows: Vec<[f32; 4]>,
    /// Spans `(s0, s1)` where nothing may be placed against the wall (door and its swing).
    pub blocked: Vec<[f32; 2]>,
    /// Wall-mounted rectangles `(s0, s1, z0, z1)` already used.
    pub mounted: Vec<[f32; 4]>,
}

/// A generated layout: geometry to render plus the `scene.json` description.
pub struct Layout {
    pub room_type: RoomType,
    pub polygon: Vec<[f64; 2]>,
    pub height: f32,
    pub geometry: SceneGeometry,
    pub objects: Vec<SceneObject>,
    pub lights: Vec<serde_json::Value>,
    pub walls: Vec<Wall>,
    /// Free-floor grid (true = free for a camera to stand), cell size [`GRID`].
    pub free: Vec<bool>,
    pub grid_w: usize,
    pub grid_h: usize,
}

/// Cell size of the free-floor grid (m).
pub const GRID: f32 = 0.05;

struct Surface {
    /// World-space AABB of the supporting top `(x0, y0, x1, y1)` and its height.
    rect: [f32; 4],
    z: f32,
    yaw: f32,
    used: Vec<[f32; 4]>,
}

struct Builder {
    rng: SplitMix64,
    g: SceneGeometry,
    objects: Vec<SceneObject>,
    lights: Vec<serde_json::Value>,
    walls: Vec<Wall>,
    height: f32,
    /// Occupancy: 0 free, 1 reserved (clearance), 2 occupied or outside.
    grid: Vec<u8>,
    /// Tallest object per cell (m).
    tall: Vec<f32>,
    gw: usize,
    gh: usize,
    surfaces: Vec<Surface>,
    palette: Palette,
}

struct Palette {
    wood: u16,
    dark_wood: u16,
    paint: u16,
    fabric: u16,
    fabric2: u16,
    white_gloss: u16,
    metal: u16,
    screen: u16,
    paper: u16,
    glass_frame: u16,
    sky: u16,
    panel: u16,
    lamp_shade: u16,
    wall: u16,
    floor: u16,
    ceiling: u16,
    cardboard: u16,
    book: Vec<u16>,
    art: Vec<u16>,
}

/// An object under construction in its local frame (x along its width, y its depth, z up).
struct Part {
    center: V3,
    half: V3,
    material: u16,
}

impl Builder {
    fn r(&mut self) -> f32 {
        self.rng.unit() as f32
    }
    fn range(&mut self, a: f32, b: f32) -> f32 {
        a + (b - a) * self.r()
    }
    fn chance(&mut self, p: f32) -> bool {
        self.r() < p
    }
    fn pick<T: Copy>(&mut self, items: &[T]) -> T {
        items[self.rng.below(items.len())]
    }
    fn mat(&mut self, name: &str, texture: Texture, gloss: Option<f32>) -> u16 {
        self.g.add_material(Material {
            name: name.into(),
            texture,
            gloss,
            emission: [0.0; 3],
        })
    }
    fn emitter(&mut self, name: &str, emission: [f32; 3]) -> u16 {
        self.g.add_material(Material {
            name: name.into(),
            texture: Texture::Solid([0.8; 3]),
            gloss: None,
            emission,
        })
    }

    fn cell(&self, x: f32, y: f32) -> Option<usize> {
        let (cx, cy) = ((x / GRID).floor(), (y / GRID).floor());
        (cx >= 0.0 && cy >= 0.0 && (cx as usize) < self.gw && (cy as usize) < self.gh)
            .then(|| cy as usize * self.gw + cx as usize)
    }

    /// Cells of a world AABB.
    fn cells(&self, r: [f32; 4]) -> Vec<usize> {
        let x0 = (r[0] / GRID).floor().max(0.0) as usize;
        let y0 = (r[1] / GRID).floor().max(0.0) as usize;
        let x1 = ((r[2] / GRID).ceil() as usize).min(self.gw);
        let y1 = ((r[3] / GRID).ceil() as usize).min(self.gh);
        let mut out = Vec::new();
        for y in y0..y1 {
            for x in x0..x1 {
                out.push(y * self.gw + x);
            }
        }
        out
    }

    fn rect_inside(&self, r: [f32; 4]) -> bool {
        r[0] >= 0.0 && r[1] >= 0.0 && r[2] <= self.gw as f32 * GRID && r[3] <= self.gh as f32 * GRID
    }

    /// True when the footprint is free (≤ `allow` everywhere).
    fn free(&self, r: [f32; 4], allow: u8) -> bool {
        self.rect_inside(r) && self.cells(r).iter().all(|&c| self.grid[c] <= allow)
    }

    fn mark(&mut self, r: [f32; 4], value: u8, height: f32) {
        for c in self.cells(r) {
            self.grid[c] = self.grid[c].max(value);
            if value == 2 {
                self.tall[c] = self.tall[c].max(height);
            }
        }
    }

    /// Adds an object assembled from local parts at `(x, y, z0)` with `yaw`; returns its
    /// world footprint AABB and registers it in `scene.json`.
    fn add_object(
        &mut self,
        class: u8,
        parts: &[Part],
        x: f32,
        y: f32,
        z0: f32,
        yaw: f32,
    ) -> [f32; 4] {
        let origin = P3::new(x, y, z0);
        let id = self.g.add_instance(class, origin, yaw);
        let (s, c) = yaw.sin_cos();
        let mut lo = V3::repeat(f32::INFINITY);
        let mut hi = V3::repeat(f32::NEG_INFINITY);
        let mut wlo = [f32::INFINITY; 2];
        let mut whi = [f32::NEG_INFINITY; 2];
        for p in parts {
            let world = V3::new(
                x + c * p.center.x - s * p.center.y,
                y + s * p.center.x + c * p.center.y,
                z0 + p.center.z,
            );
            self.g.cuboid(P3::from(world), p.half, yaw, p.material, id);
            lo = lo.inf(&(p.center - p.half));
            hi = hi.sup(&(p.center + p.half));
            for sx in [-1.0, 1.0] {
                for sy in [-1.0, 1.0] {
                    let lx = p.center.x + sx * p.half.x;
                    let ly = p.center.y + sy * p.half.y;
                    let wx = x + c * lx - s * ly;
                    let wy = y + s * lx + c * ly;
                    wlo = [wlo[0].min(wx), wlo[1].min(wy)];
                    whi = [whi[0].max(wx), whi[1].max(wy)];
                }
            }
        }
        let mid = (lo + hi) / 2.0;
        let half = (hi - lo) / 2.0;
        self.objects.push(SceneObject {
            id,
            class,
            class_name: labels::name(class).into(),
            obb: OrientedBox {
                center: [
                    (x + c * mid.x - s * mid.y) as f64,
                    (y + s * mid.x + c * mid.y) as f64,
                    (z0 + mid.z) as f64,
                ],
                half_extents: [half.x as f64, half.y as f64, half.z as f64],
                yaw: yaw as f64,
            },
        });
        [wlo[0], wlo[1], whi[0], whi[1]]
    }

    fn add_surface(&mut self, rect: [f32; 4], z: f32, yaw: f32) {
        self.surfaces.push(Surface {
            rect,
            z,
            yaw,
            used: Vec::new(),
        });
    }

    /// Finds a spot of `w × d` (world-axis aligned after yaw) on a support surface.
    fn place_on_surface(&mut self, surface: usize, w: f32, d: f32) -> Option<(f32, f32, f32, f32)> {
        let (rect, z, yaw) = {
            let s = &self.surfaces[surface];
            (s.rect, s.z, s.yaw)
        };
        let swap = ((yaw / FRAC_PI_2).round() as i32).rem_euclid(2) == 1;
        let (ww, dd) = if swap { (d, w) } else { (w, d) };
        for _ in 0..20 {
            if rect[2] - rect[0] < ww + 0.02 || rect[3] - rect[1] < dd + 0.02 {
                return None;
            }
            let x = self.range(rect[0] + ww / 2.0 + 0.01, rect[2] - ww / 2.0 - 0.01);
            let y = self.range(rect[1] + dd / 2.0 + 0.01, rect[3] - dd / 2.0 - 0.01);
            let r = [x - ww / 2.0, y - dd / 2.0, x + ww / 2.0, y + dd / 2.0];
            let overlaps = self.surfaces[surface]
                .used
                .iter()
                .any(|u| r[0] < u[2] && r[2] > u[0] && r[1] < u[3] && r[3] > u[1]);
            if !overlaps {
                self.surfaces[surface].used.push(r);
                return Some((x, y, z, yaw));
            }
        }
        None
    }

    /// Tries to place an object of `w × d` against a wall (its back on the wall, facing the
    /// room), with `front` metres of clearance kept free in front of it.
    fn spot_against_wall(
        &mut self,
        w: f32,
        d: f32,
        h: f32,
        front: f32,
        corner: bool,
    ) -> Option<(f32, f32, f32)> {
        for _ in 0..60 {
            let wi = self.rng.below(self.walls.len());
            let wall = self.walls[wi].clone();
            if wall.length < w + 0.1 {
                continue;
            }
            let s0 = if corner {
                if self.chance(0.5) {
                    0.02
                } else {
                    wall.length - w - 0.02
                }
            } else {
                self.range(0.05, wall.length - w - 0.05)
            };
            let s1 = s0 + w;
            if wall.blocked.iter().any(|b| s0 < b[1] && s1 > b[0]) {
                continue;
            }
            if wall
                .windows
                .iter()
                .any(|win| s0 < win[1] && s1 > win[0] && h > win[2] - 0.05)
            {
                continue;
            }
            let sm = (s0 + s1) / 2.0;
            let cx = wall.a[0] + wall.dir[0] * sm + wall.inward[0] * (d / 2.0 + 0.01);
            let cy = wall.a[1] + wall.dir[1] * sm + wall.inward[1] * (d / 2.0 + 0.01);
            let yaw = wall.inward[1].atan2(wall.inward[0]) - FRAC_PI_2;
            let fp = footprint(cx, cy, w, d, yaw);
            if !self.free(fp, 0) {
                continue;
            }
            let fx = cx + wall.inward[0] * (d / 2.0 + front / 2.0);
            let fy = cy + wall.inward[1] * (d / 2.0 + front / 2.0);
            let clear = footprint(fx, fy, w, front, yaw);
            if front > 0.0 && !self.free(clear, 1) {
                continue;
            }
            self.mark(fp, 2, h);
            if front > 0.0 {
                self.mark(clear, 1, 0.0);
            }
            return Some((cx, cy, yaw));
        }
        None
    }

    /// Tries to place an object of `w × d` freely in the room with a margin around it.
    fn spot_in_middle(&mut self, w: f32, d: f32, h: f32, margin: f32) -> Option<(f32, f32, f32)> {
        let (mw, mh) = (self.gw as f32 * GRID, self.gh as f32 * GRID);
        for _ in 0..80 {
            let yaw = self.pick(&[0.0, FRAC_PI_2, PI, -FRAC_PI_2]);
            let x = self.range(0.3, mw - 0.3);
            let y = self.range(0.3, mh - 0.3);
            let fp = footprint(x, y, w, d, yaw);
            let grown = [
                fp[0] - margin,
                fp[1] - margin,
                fp[2] + margin,
                fp[3] + margin,
            ];
            if self.free(grown, 0) {
                self.mark(fp, 2, h);
                self.mark(grown, 1, 0.0);
                return Some((x, y, yaw));
            }
        }
        None
    }

    /// Tries to place a footprint exactly at `(x, y, yaw)`.
    fn spot_at(&mut self, x: f32, y: f32, w: f32, d: f32, h: f32, yaw: f32, allow: u8) -> bool {
        let fp = footprint(x, y, w, d, yaw);
        if self.free(fp, allow) {
            self.mark(fp, 2, h);
            true
        } else {
            false
        }
    }

    /// Finds a free wall rectangle of `w × h` with its bottom at `z0` (not over windows, the
    /// door, other mounted items, or behind furniture taller than `z0`).
    fn spot_on_wall(&mut self, w: f32, h: f32, z0: f32) -> Option<(usize, f32)> {
        for _ in 0..60 {
            let wi = self.rng.below(self.walls.len());
            let wall = &self.walls[wi];
            if wall.length < w + 0.2 || z0 + h > self.height - 0.05 {
                continue;
            }
            let s0 = self.range(0.1, wall.length - w - 0.1);
            let wall = &self.walls[wi];
            let s1 = s0 + w;
            let z1 = z0 + h;
            let hit = |r: &[f32; 4]| {
                s0 < r[1] + 0.05 && s1 > r[0] - 0.05 && z0 < r[3] + 0.05 && z1 > r[2] - 0.05
            };
            if wall.windows.iter().any(hit) || wall.mounted.iter().any(hit) {
                continue;
            }
            if wall.blocked.iter().any(|b| s0 < b[1] && s1 > b[0]) && z0 < 2.2 {
                continue;
            }
            // Furniture in front must be lower than the mount.
            let mut blocked = false;
            let steps = (w / GRID).ceil() as usize + 1;
            for k in 0..steps {
                let s = s0 + k as f32 * w / steps as f32;
                for depth in [0.05, 0.25] {
                    let x = wall.a[0] + wall.dir[0] * s + wall.inward[0] * depth;
                    let y = wall.a[1] + wall.dir[1] * s + wall.inward[1] * depth;
                    if self.cell(x, y).is_some_and(|c| self.tall[c] > z0 - 0.02) {
                        blocked = true;
                    }
                }
            }
            if blocked {
                continue;
            }
            self.walls[wi].mounted.push([s0, s1, z0, z1]);
            return Some((wi, s0 + w / 2.0));
        }
        None
    }

    /// Adds a flat wall-mounted object of `w × thick × h` centred at wall coordinate `s`.
    fn mount(
        &mut self,
        class: u8,
        wi: usize,
        s: f32,
        z0: f32,
        w: f32,
        h: f32,
        thick: f32,
        parts: Vec<Part>,
    ) {
        let wall = self.walls[wi].clone();
        let x = wall.a[0] + wall.dir[0] * s + wall.inward[0] * (thick / 2.0 + 0.002);
        let y = wall.a[1] + wall.dir[1] * s + wall.inward[1] * (thick / 2.0 + 0.002);
        let yaw = wall.inward[1].atan2(wall.inward[0]) - FRAC_PI_2;
        let _ = (w, h);
        self.add_object(class, &parts, x, y, z0, yaw);
    }
}

/// World AABB of a `w × d` rectangle centred at `(x, y)` rotated by `yaw`.
fn footprint(x: f32, y: f32, w: f32, d: f32, yaw: f32) -> [f32; 4] {
    let (s, c) = yaw.sin_cos();
    let ex = (c * w / 2.0).abs() + (s * d / 2.0).abs();
    let ey = (s * w / 2.0).abs() + (c * d / 2.0).abs();
    [x - ex, y - ey, x + ex, y + ey]
}

fn part(cx: f32, cy: f32, cz: f32, hx: f32, hy: f32, hz: f32, material: u16) -> Part {
    Part {
        center: V3::new(cx, cy, cz),
        half: V3::new(hx, hy, hz),
        material,
    }
}

/// Four legs and a top: a table/desk/stool of `w × d × h` (local origin at floor centre).
fn table_parts(w: f32, d: f32, h: f32, top: f32, leg: f32, m: u16) -> Vec<Part> {
    let mut p = vec![part(
        0.0,
        0.0,
        h - top / 2.0,
        w / 2.0,
        d / 2.0,
        top / 2.0,
        m,
    )];
    for (sx, sy) in [(-1.0, -1.0), (1.0, -1.0), (-1.0, 1.0), (1.0, 1.0)] {
        p.push(part(
            sx * (w / 2.0 - leg),
            sy * (d / 2.0 - leg),
            (h - top) / 2.0,
            leg / 2.0,
            leg / 2.0,
            (h - top) / 2.0,
            m,
        ));
    }
    p
}

/// Generates the layout of scene `seed` for `room_type`.
pub fn generate(seed: u64, room_type: RoomType) -> Layout {
    let mut rng = SplitMix64::new(seed ^ 0x5eed_1a70);
    let mut ur = || rng.unit() as f32;
    // Footprint.
    let (w, d) = match room_type {
        RoomType::Bathroom => (2.4 + 1.2 * ur(), 2.2 + 1.2 * ur()),
        RoomType::Kitchen | RoomType::Study | RoomType::Office => {
            (3.0 + 2.0 * ur(), 3.0 + 1.8 * ur())
        }
        RoomType::Corridor => (1.5 + 1.1 * ur(), 6.0 + 6.0 * ur()),
        RoomType::OpenPlan => (6.5 + 3.5 * ur(), 5.0 + 3.0 * ur()),
        _ => (3.6 + 2.4 * ur(), 3.4 + 2.2 * ur()),
    };
    let l_shape = !matches!(room_type, RoomType::Bathroom | RoomType::Corridor) && ur() < 0.3;
    let height = 2.4 + 0.8 * ur();
    let (na, nb) = (w * (0.3 + 0.15 * ur()), d * (0.3 + 0.15 * ur()));
    let polygon: Vec<[f32; 2]> = if l_shape {
        vec![
            [0.0, 0.0],
            [w, 0.0],
            [w, d - nb],
            [w - na, d - nb],
            [w - na, d],
            [0.0, d],
        ]
    } else {
        vec![[0.0, 0.0], [w, 0.0], [w, d], [0.0, d]]
    };
    let walls: Vec<Wall> = (0..polygon.len())
        .map(|i| {
            let a = polygon[i];
            let b = polygon[(i + 1) % polygon.len()];
            let (dx, dy) = (b[0] - a[0], b[1] - a[1]);
            let len = (dx * dx + dy * dy).sqrt();
            Wall {
                a,
                b,
                length: len,
                dir: [dx / len, dy / len],
                inward: [-dy / len, dx / len],
                windows: Vec::new(),
                blocked: Vec::new(),
                mounted: Vec::new(),
            }
        })
        .collect();
    let (gw, gh) = ((w / GRID).ceil() as usize, (d / GRID).ceil() as usize);
    let mut grid = vec![0u8; gw * gh];
    if l_shape {
        for y in 0..gh {
            for x in 0..gw {
                let (px, py) = ((x as f32 + 0.5) * GRID, (y as f32 + 0.5) * GRID);
                if px > w - na - GRID && py > d - nb - GRID {
                    grid[y * gw + x] = 2;
                }
            }
        }
    }
    let mut b = Builder {
        rng: SplitMix64::new(seed),
        g: SceneGeometry::default(),
        objects: Vec::new(),
        lights: Vec::new(),
        walls,
        height,
        tall: vec![0.0; gw * gh],
        grid,
        gw,
        gh,
        surfaces: Vec::new(),
        palette: Palette {
            wood: 0,
            dark_wood: 0,
            paint: 0,
            fabric: 0,
            fabric2: 0,
            white_gloss: 0,
            metal: 0,
            screen: 0,
            paper: 0,
            glass_frame: 0,
            sky: 0,
            panel: 0,
            lamp_shade: 0,
            wall: 0,
            floor: 0,
            ceiling: 0,
            cardboard: 0,
            book: vec![],
            art: vec![],
        },
    };
    make_palette(&mut b, room_type);
    build_shell(&mut b, &polygon, room_type);
    furnish(&mut b, room_type);
    // Free floor for cameras: cells not occupied and ≥ 0.4 m from walls.
    let margin = (0.4 / GRID) as usize;
    let free: Vec<bool> = (0..gw * gh)
        .map(|c| {
            let (x, y) = (c % gw, c / gw);
            if x < margin || y < margin || x + margin >= gw || y + margin >= gh {
                return false;
            }
            // Also away from the L notch and from furniture (0.25 m).
            let m = (0.25 / GRID) as usize;
            for yy in y.saturating_sub(m)..(y + m + 1).min(gh) {
                for xx in x.saturating_sub(m)..(x + m + 1).min(gw) {
                    if b.grid[yy * gw + xx] == 2 {
                        return false;
                    }
                }
            }
            let mn = margin;
            for yy in y.saturating_sub(mn)..(y + mn + 1).min(gh) {
                for xx in x.saturating_sub(mn)..(x + mn + 1).min(gw) {
                    let (px, py) = ((xx as f32 + 0.5) * GRID, (yy as f32 + 0.5) * GRID);
                    if l_shape && px > w - na - GRID && py > d - nb - GRID {
                        return false;
                    }
                }
            }
            true
        })
        .collect();
    Layout {
        room_type,
        polygon: polygon.iter().map(|p| [p[0] as f64, p[1] as f64]).collect(),
        height,
        geometry: b.g,
        objects: b.objects,
        lights: b.lights,
        walls: b.walls,
        free,
        grid_w: gw,
        grid_h: gh,
    }
}

fn make_palette(b: &mut Builder, room: RoomType) {
    let woods = [
        rgb8(186, 140, 95),
        rgb8(150, 105, 65),
        rgb8(205, 170, 125),
        rgb8(120, 80, 50),
    ];
    let wood = b.pick(&woods);
    let light = [wood[0] * 1.15, wood[1] * 1.15, wood[2] * 1.15].map(|v: f32| v.min(1.0));
    let dark = [wood[0] * 0.55, wood[1] * 0.5, wood[2] * 0.45];
    let scale = b.range(0.008, 0.02);
    b.palette.wood = b.mat("wood", Texture::Wood { light, dark, scale }, Some(0.35));
    b.palette.dark_wood = b.mat(
        "dark_wood",
        Texture::Wood {
            light: dark,
            dark: [dark[0] * 0.5, dark[1] * 0.5, dark[2] * 0.5],
            scale,
        },
        Some(0.3),
    );
    let paints = [
        rgb8(235, 235, 230),
        rgb8(90, 110, 130),
        rgb8(60, 60, 65),
        rgb8(200, 60, 50),
        rgb8(225, 215, 190),
    ];
    let paint = b.pick(&paints);
    b.palette.paint = b.mat("paint", Texture::Solid(paint), Some(0.25));
    let fabrics = [
        rgb8(70, 90, 150),
        rgb8(150, 60, 60),
        rgb8(110, 120, 100),
        rgb8(190, 180, 160),
        rgb8(60, 60, 60),
        rgb8(170, 120, 70),
    ];
    let f1 = b.pick(&fabrics);
    let f2 = b.pick(&fabrics);
    let period = b.range(0.003, 0.008);
    b.palette.fabric = b.mat("fabric", Texture::Fabric { color: f1, period }, None);
    b.palette.fabric2 = b.mat("fabric2", Texture::Fabric { color: f2, period }, None);
    b.palette.white_gloss = b.mat("ceramic", Texture::Solid(rgb8(240, 240, 240)), Some(0.08));
    b.palette.metal = b.mat("metal", Texture::Solid(rgb8(180, 182, 185)), Some(0.15));
    b.palette.screen = b.mat("screen", Texture::Solid(rgb8(15, 15, 18)), Some(0.05));
    b.palette.paper = b.mat("paper", Texture::Solid(rgb8(245, 245, 240)), None);
    b.palette.glass_frame = b.mat("frame", Texture::Solid(rgb8(235, 235, 235)), Some(0.3));
    b.palette.cardboard = b.mat("cardboard", Texture::Solid(rgb8(185, 150, 105)), None);
    let sky_i = b.range(2.0, 5.0);
    b.palette.sky = b.emitter("sky", [0.85 * sky_i, 0.92 * sky_i, 1.0 * sky_i]);
    let panel_i = b.range(6.0, 12.0);
    b.palette.panel = b.emitter(
        "ceiling_light",
        [1.0 * panel_i, 0.95 * panel_i, 0.85 * panel_i],
    );
    let lamp_i = b.range(2.0, 5.0);
    b.palette.lamp_shade = b.emitter("lamp_shade", [1.0 * lamp_i, 0.85 * lamp_i, 0.6 * lamp_i]);
    // Shell.
    let wall_tex = if b.chance(0.4) {
        let a = b.pick(&[
            rgb8(225, 215, 195),
            rgb8(200, 210, 215),
            rgb8(215, 200, 200),
            rgb8(205, 215, 195),
        ]);
        Texture::Wallpaper {
            a,
            b: [a[0] * 0.88, a[1] * 0.88, a[2] * 0.88],
            width: b.range(0.05, 0.2),
        }
    } else {
        Texture::Solid(b.pick(&[
            rgb8(240, 238, 232),
            rgb8(225, 225, 215),
            rgb8(210, 220, 225),
            rgb8(235, 225, 210),
            rgb8(190, 200, 185),
        ]))
    };
    b.palette.wall = b.mat("wall", wall_tex, None);
    let floor_tex = match room {
        RoomType::Bathroom | RoomType::Kitchen => Texture::Tiles {
            tile: b.pick(&[
                rgb8(225, 225, 220),
                rgb8(180, 175, 165),
                rgb8(120, 120, 125),
            ]),
            grout: rgb8(90, 90, 90),
            size: b.range(0.2, 0.45),
        },
        _ if b.chance(0.6) => Texture::Parquet {
            light,
            dark: [wood[0] * 0.7, wood[1] * 0.65, wood[2] * 0.6],
            width: b.range(0.08, 0.16),
        },
        _ => Texture::Tiles {
            tile: rgb8(200, 195, 185),
            grout: rgb8(120, 115, 110),
            size: b.range(0.3, 0.6),
        },
    };
    b.palette.floor = b.mat("floor", floor_tex, Some(0.4));
    b.palette.ceiling = b.mat("ceiling", Texture::Solid(rgb8(245, 245, 242)), None);
    let colours = [
        rgb8(160, 40, 40),
        rgb8(40, 70, 140),
        rgb8(40, 110, 60),
        rgb8(200, 160, 40),
        rgb8(90, 50, 110),
        rgb8(30, 30, 30),
        rgb8(220, 220, 210),
    ];
    b.palette.book = colours
        .iter()
        .map(|&c| b.mat("book", Texture::Solid(c), Some(0.4)))
        .collect();
    b.palette.art = (0..3)
        .map(|_| {
            let a = b.pick(&colours);
            let c = b.pick(&colours);
            let width = b.range(0.02, 0.15);
            b.mat("art", Texture::Wallpaper { a, b: c, width }, Some(0.2))
        })
        .collect();
}

/// Floor, ceiling, walls with window holes, windows (frame, reveal, sky), the door, ceiling
/// lights.
fn build_shell(b: &mut Builder, polygon: &[[f32; 2]], room: RoomType) {
    let h = b.height;
    // Floor and ceiling: decompose the polygon into axis-aligned rectangles.
    let xs: Vec<f32> = polygon.iter().map(|p| p[0]).collect();
    let ys: Vec<f32> = polygon.iter().map(|p| p[1]).collect();
    let (w, d) = (
        xs.iter().cloned().fold(0.0, f32::max),
        ys.iter().cloned().fold(0.0, f32::max),
    );
    let rects: Vec<[f32; 4]> = if polygon.len() == 6 {
        let (nx, ny) = (polygon[3][0], polygon[3][1]);
        vec![[0.0, 0.0, w, ny], [0.0, ny, nx, d]]
    } else {
        vec![[0.0, 0.0, w, d]]
    };
    let floor_id = b.g.add_instance(class!("floor"), P3::origin(), 0.0);
    let ceil_id = b.g.add_instance(class!("ceiling"), P3::origin(), 0.0);
    let (fm, cm) = (b.palette.floor, b.palette.ceiling);
    for r in &rects {
        let (sx, sy) = (r[2] - r[0], r[3] - r[1]);
        b.g.quad(
            P3::new(r[0], r[1], 0.0),
            V3::new(sx, 0.0, 0.0),
            V3::new(0.0, sy, 0.0),
            fm,
            floor_id,
        );
        b.g.quad(
            P3::new(r[0], r[1], h),
            V3::new(0.0, sy, 0.0),
            V3::new(sx, 0.0, 0.0),
            cm,
            ceil_id,
        );
    }
    for (id, class) in [(floor_id, "floor"), (ceil_id, "ceiling")] {
        let z = if class == "floor" { 0.0 } else { h as f64 };
        b.objects.push(SceneObject {
            id,
            class: if class == "floor" {
                class!("floor")
            } else {
                class!("ceiling")
            },
            class_name: class.into(),
            obb: OrientedBox {
                center: [w as f64 / 2.0, d as f64 / 2.0, z],
                half_extents: [w as f64 / 2.0, d as f64 / 2.0, 0.0],
                yaw: 0.0,
            },
        });
    }
    // Door on one wall (a closed door panel on the wall surface), windows on others.
    let n_walls = b.walls.len();
    let door_wall = b.rng.below(n_walls);
    let dw = b.range(0.8, 0.95);
    let dh = b.range(2.0, 2.15).min(h - 0.15);
    place_door(b, door_wall, dw, dh);
    if room == RoomType::Corridor {
        // More doors along the long walls, one every few metres.
        let long: Vec<usize> = (0..n_walls).filter(|&i| b.walls[i].length > 3.0).collect();
        let extra = 2 + b.rng.below(4);
        for _ in 0..extra {
            let wi = long[b.rng.below(long.len())];
            let (dw, dh) = (b.range(0.8, 0.95), b.range(2.0, 2.15).min(h - 0.15));
            place_door(b, wi, dw, dh);
        }
    }
    let n_windows = match room {
        RoomType::Bathroom => 1,
        RoomType::Corridor => b.rng.below(2),
        RoomType::OpenPlan => 2 + b.rng.below(2),
        _ => 1 + b.rng.below(2),
    };
    let mut window_walls: Vec<usize> = (0..n_walls).filter(|&i| i != door_wall).collect();
    for k in 0..n_windows.min(window_walls.len()) {
        let j = k + b.rng.below(window_walls.len() - k);
        window_walls.swap(k, j);
        let wi = window_walls[k];
        let len = b.walls[wi].length;
        let ww = b.range(0.8, 1.8).min(len - 0.6);
        if ww < 0.5 {
            continue;
        }
        let sill = if room == RoomType::Bathroom {
            b.range(1.1, 1.4)
        } else {
            b.range(0.7, 1.0)
        };
        let wh = b.range(1.0, 1.5).min(h - sill - 0.25);
        let s0 = b.range(0.3, len - ww - 0.3);
        b.walls[wi].windows.push([s0, s0 + ww, sill, sill + wh]);
    }
    // Wall quads around the window holes, plus window frames, reveals and sky emitters.
    let wall_mat = b.palette.wall;
    for wi in 0..n_walls {
        let wall = b.walls[wi].clone();
        let wall_id = b.g.add_instance(
            class!("wall"),
            P3::new(wall.a[0], wall.a[1], 0.0),
            wall.dir[1].atan2(wall.dir[0]),
        );
        let origin =
            |s: f32, z: f32| P3::new(wall.a[0] + wall.dir[0] * s, wall.a[1] + wall.dir[1] * s, z);
        let along = |l: f32| V3::new(wall.dir[0] * l, wall.dir[1] * l, 0.0);
        let up = |l: f32| V3::new(0.0, 0.0, l);
        // Breakpoints along the wall.
        let mut cuts = vec![0.0, wall.length];
        for win in &wall.windows {
            cuts.push(win[0]);
            cuts.push(win[1]);
        }
        cuts.sort_by(f32::total_cmp);
        for pair in cuts.windows(2) {
            let (s0, s1) = (pair[0], pair[1]);
            if s1 - s0 < 1e-4 {
                continue;
            }
            let mid = (s0 + s1) / 2.0;
            match wall.windows.iter().find(|win| mid > win[0] && mid < win[1]) {
                None => {
                    b.g.quad(origin(s0, 0.0), up(h), along(s1 - s0), wall_mat, wall_id)
                }
                Some(win) => {
                    b.g.quad(
                        origin(s0, 0.0),
                        up(win[2]),
                        along(s1 - s0),
                        wall_mat,
                        wall_id,
                    );
                    b.g.quad(
                        origin(s0, win[3]),
                        up(h - win[3]),
                        along(s1 - s0),
                        wall_mat,
                        wall_id,
                    );
                }
            }
        }
        b.objects.push(SceneObject {
            id: wall_id,
            class: 1,
            class_name: "wall".into(),
            obb: OrientedBox {
                center: [
                    ((wall.a[0] + wall.b[0]) / 2.0) as f64,
                    ((wall.a[1] + wall.b[1]) / 2.0) as f64,
                    h as f64 / 2.0,
                ],
                half_extents: [wall.length as f64 / 2.0, 0.0, h as f64 / 2.0],
                yaw: wall.dir[1].atan2(wall.dir[0]) as f64,
            },
        });
        for win in &wall.windows {
            let (s0, s1, z0, z1) = (win[0], win[1], win[2], win[3]);
            let depth = 0.12;
            let out = V3::new(-wall.inward[0] * depth, -wall.inward[1] * depth, 0.0);
            let win_id = b.g.add_instance(
                class!("window"),
                origin(s0, z0),
                wall.dir[1].atan2(wall.dir[0]),
            );
            let (fm, sky) = (b.palette.glass_frame, b.palette.sky);
            // Reveals (facing into the opening) and the sky panel closing the opening.
            b.g.quad(origin(s0, z0), along(s1 - s0), out, fm, win_id); // sill, normal up
            b.g.quad(origin(s0, z1), out, along(s1 - s0), fm, win_id); // head, normal down
            b.g.quad(origin(s0, z0), out, up(z1 - z0), fm, win_id); // jamb at s0
            b.g.quad(origin(s1, z0), up(z1 - z0), out, fm, win_id); // jamb at s1
            b.g.quad(
                origin(s0, z0) + out,
                up(z1 - z0),
                along(s1 - s0),
                sky,
                win_id,
            );
            // Mullion and transom bars, slightly inside the opening.
            let bar = 0.03;
            let inset = V3::new(-wall.inward[0] * 0.06, -wall.inward[1] * 0.06, 0.0);
            let centre = origin((s0 + s1) / 2.0, (z0 + z1) / 2.0) + inset;
            let yaw = wall.dir[1].atan2(wall.dir[0]);
            b.g.cuboid(
                centre,
                V3::new(bar / 2.0, 0.02, (z1 - z0) / 2.0),
                yaw,
                fm,
                win_id,
            );
            b.g.cuboid(
                centre,
                V3::new((s1 - s0) / 2.0, 0.02, bar / 2.0),
                yaw,
                fm,
                win_id,
            );
            let c = origin((s0 + s1) / 2.0, (z0 + z1) / 2.0);
            b.objects.push(SceneObject {
                id: win_id,
                class: 9,
                class_name: "window".into(),
                obb: OrientedBox {
                    center: [c.x as f64, c.y as f64, c.z as f64],
                    half_extents: [
                        (s1 - s0) as f64 / 2.0,
                        depth as f64 / 2.0,
                        (z1 - z0) as f64 / 2.0,
                    ],
                    yaw: yaw as f64,
                },
            });
            b.lights
                .push(serde_json::json!({"type": "window_sky", "instance": win_id}));
        }
    }
    // Curtains or blinds at windows.
    for wi in 0..n_walls {
        for win in b.walls[wi].windows.clone() {
            let (s0, s1, z0, z1) = (win[0], win[1], win[2], win[3]);
            if b.chance(0.55) {
                let cw = b.range(0.25, 0.45);
                let bottom = if b.chance(0.5) { 0.02 } else { z0 - 0.1 };
                let top = (z1 + 0.2).min(h - 0.02);
                let fabric = b.palette.fabric2;
                for s in [s0 - cw / 2.0 + 0.05, s1 + cw / 2.0 - 0.05] {
                    if s - cw / 2.0 < 0.0 || s + cw / 2.0 > b.walls[wi].length {
                        continue;
                    }
                    let parts = vec![part(
                        0.0,
                        0.0,
                        (top - bottom) / 2.0,
                        cw / 2.0,
                        0.03,
                        (top - bottom) / 2.0,
                        fabric,
                    )];
                    b.walls[wi]
                        .mounted
                        .push([s - cw / 2.0, s + cw / 2.0, bottom, top]);
                    let wall = b.walls[wi].clone();
                    let x = wall.a[0] + wall.dir[0] * s + wall.inward[0] * 0.1;
                    let y = wall.a[1] + wall.dir[1] * s + wall.inward[1] * 0.1;
                    let yaw = wall.inward[1].atan2(wall.inward[0]) - FRAC_PI_2;
                    b.add_object(class!("curtain"), &parts, x, y, bottom, yaw);
                    if bottom < 0.1 {
                        let fp = footprint(x, y, cw, 0.1, yaw);
                        b.mark(fp, 2, top);
                    }
                }
            } else if b.chance(0.5) {
                let drop = (z1 - z0) * b.range(0.25, 0.6);
                let paint = b.palette.paint;
                let wall = b.walls[wi].clone();
                let sm = (s0 + s1) / 2.0;
                let x = wall.a[0] + wall.dir[0] * sm + wall.inward[0] * 0.02;
                let y = wall.a[1] + wall.dir[1] * sm + wall.inward[1] * 0.02;
                let yaw = wall.inward[1].atan2(wall.inward[0]) - FRAC_PI_2;
                let parts = vec![part(
                    0.0,
                    0.0,
                    drop / 2.0,
                    (s1 - s0) / 2.0 + 0.03,
                    0.01,
                    drop / 2.0,
                    paint,
                )];
                b.add_object(class!("blinds"), &parts, x, y, z1 - drop, yaw);
            }
            // A radiator (other structure) under some windows.
            if b.chance(0.3) && z0 > 0.6 {
                let rw = (s1 - s0) * 0.8;
                let metal = b.palette.white_gloss;
                let wall = b.walls[wi].clone();
                let sm = (s0 + s1) / 2.0;
                let x = wall.a[0] + wall.dir[0] * sm + wall.inward[0] * 0.07;
                let y = wall.a[1] + wall.dir[1] * sm + wall.inward[1] * 0.07;
                let yaw = wall.inward[1].atan2(wall.inward[0]) - FRAC_PI_2;
                if b.spot_at(x, y, rw, 0.1, 0.6, yaw, 1) {
                    let parts = vec![part(0.0, 0.0, 0.35, rw / 2.0, 0.04, 0.25, metal)];
                    b.add_object(class!("otherstructure"), &parts, x, y, 0.0, yaw);
                }
            }
        }
    }
    // Ceiling light panels: one or two; a row down a corridor, a grid over an open plan.
    let (nx, ny) = match room {
        RoomType::Corridor => (1, (d / 2.5).ceil() as usize),
        RoomType::OpenPlan => (2 + (w > 8.0) as usize, 2),
        _ => (if w * d > 16.0 { 2 } else { 1 }, 1),
    };
    for k in 0..nx * ny {
        let (px, py) = if nx * ny == 1 {
            (w * 0.5 * b.range(0.8, 1.2), d * 0.5 * b.range(0.8, 1.2))
        } else if ny == 1 {
            (w * (0.3 + 0.4 * k as f32), d * 0.5)
        } else {
            let (i, j) = (k % nx, k / nx);
            (
                w * (i as f32 + 0.5) / nx as f32,
                d * (j as f32 + 0.5) / ny as f32,
            )
        };
        let (px, py) = if polygon.len() == 6 && ny > 1 {
            // A grid cell in the notch of an L has no ceiling: no panel.
            if px > polygon[3][0] - 0.3 && py > polygon[3][1] - 0.3 {
                continue;
            }
            (px, py)
        } else if polygon.len() == 6 {
            (px.min(polygon[3][0] - 0.5), py.min(polygon[3][1] - 0.5))
        } else {
            (px, py)
        };
        let (lw, ld) = (b.range(0.3, 0.8), b.range(0.3, 0.6));
        let panel = b.palette.panel;
        let parts = vec![part(0.0, 0.0, -0.015, lw / 2.0, ld / 2.0, 0.015, panel)];
        let id = b.g.instances.len() as u32 + 1;
        b.add_object(class!("lamp"), &parts, px, py, h - 0.001, 0.0);
        b.lights
            .push(serde_json::json!({"type": "ceiling_panel", "instance": id, "size": [lw, ld]}));
    }
}

/// A closed door `dw × dh` on wall `wi` at a random free span (none if the wall is too short
/// or the span is taken by an earlier door), with its swing area kept clear.
fn place_door(b: &mut Builder, wi: usize, dw: f32, dh: f32) {
    if b.walls[wi].length <= dw + 0.4 {
        return;
    }
    let len = b.walls[wi].length;
    let s0 = b.range(0.15, len - dw - 0.15);
    if b.walls[wi]
        .blocked
        .iter()
        .any(|r| s0 - 0.1 < r[1] && s0 + dw + 0.1 > r[0])
    {
        return;
    }
    b.walls[wi].blocked.push([s0 - 0.1, s0 + dw + 0.1]);
    b.walls[wi]
        .mounted
        .push([s0 - 0.1, s0 + dw + 0.1, 0.0, dh + 0.1]);
    let door_mat = if b.chance(0.5) {
        b.palette.wood
    } else {
        b.palette.glass_frame
    };
    let metal = b.palette.metal;
    let parts = vec![
        part(0.0, 0.0, dh / 2.0, dw / 2.0, 0.02, dh / 2.0, door_mat),
        part(dw * 0.38, -0.04, 1.0, 0.05, 0.02, 0.012, metal),
    ];
    let wall = b.walls[wi].clone();
    let sm = s0 + dw / 2.0;
    let x = wall.a[0] + wall.dir[0] * sm + wall.inward[0] * 0.022;
    let y = wall.a[1] + wall.dir[1] * sm + wall.inward[1] * 0.022;
    let yaw = wall.inward[1].atan2(wall.inward[0]) - FRAC_PI_2;
    // Local −y is the room side for parts: flip so the handle faces the room.
    b.add_object(class!("door"), &parts, x, y, 0.0, yaw + PI);
    // Keep the swing area clear.
    let fx = wall.a[0] + wall.dir[0] * sm + wall.inward[0] * 0.5;
    let fy = wall.a[1] + wall.dir[1] * sm + wall.inward[1] * 0.5;
    let fp = footprint(fx, fy, dw + 0.2, 1.0, yaw);
    b.mark(fp, 1, 0.0);
}

fn add_books(b: &mut Builder, surface: usize, n: usize) {
    for _ in 0..n {
        let (bw, bd, bh) = (
            b.range(0.02, 0.05),
            b.range(0.15, 0.22),
            b.range(0.15, 0.28),
        );
        if let Some((x, y, z, yaw)) = b.place_on_surface(surface, bw, bd) {
            let m = b.pick(&b.palette.book.clone());
            let parts = vec![part(0.0, 0.0, bh / 2.0, bw / 2.0, bd / 2.0, bh / 2.0, m)];
            b.add_object(class!("books"), &parts, x, y, z, yaw);
        }
    }
}

fn add_small(b: &mut Builder, surface: usize, class: Small) {
    let (w, d, h, m) = match class {
        Small::Lamp => (0.25, 0.25, 0.45, b.palette.lamp_shade),
        Small::Paper => (0.21, 0.3, 0.004, b.palette.paper),
        Small::Books => (0.17, 0.24, 0.05, b.palette.book[0]),
        Small::Box => (0.3, 0.25, 0.2, b.palette.cardboard),
        Small::Television => (0.6, 0.18, 0.4, b.palette.screen),
        Small::Towel => (0.3, 0.2, 0.06, b.palette.fabric),
        Small::OtherProp => (0.12, 0.12, 0.25, b.palette.white_gloss),
    };
    let Some((x, y, z, yaw)) = b.place_on_surface(surface, w, d) else {
        return;
    };
    let class_id = class.class_id();
    match class {
        Small::Lamp => {
            let id = b.g.add_instance(class_id, P3::new(x, y, z), yaw);
            let metal = b.palette.metal;
            b.g.prism(P3::new(x, y, z), 0.07, 0.02, 10, false, metal, id);
            b.g.prism(P3::new(x, y, z + 0.02), 0.012, 0.22, 6, false, metal, id);
            b.g.prism(P3::new(x, y, z + 0.24), 0.12, 0.2, 12, false, m, id);
            b.objects.push(SceneObject {
                id,
                class: class_id,
                class_name: "lamp".into(),
                obb: OrientedBox {
                    center: [x as f64, y as f64, (z + 0.22) as f64],
                    half_extents: [0.12, 0.12, 0.22],
                    yaw: 0.0,
                },
            });
            b.lights
                .push(serde_json::json!({"type": "lamp", "instance": id}));
        }
        Small::Television => {
            let parts = vec![
                part(0.0, 0.0, 0.01, 0.12, 0.08, 0.01, b.palette.metal),
                part(0.0, 0.0, 0.08, 0.02, 0.02, 0.07, b.palette.metal),
                part(0.0, 0.0, 0.15 + h / 2.0, w / 2.0, 0.025, h / 2.0, m),
            ];
            b.add_object(class_id, &parts, x, y, z, yaw);
        }
        Small::OtherProp => {
            let id = b.g.add_instance(class_id, P3::new(x, y, z), yaw);
            let r = b.range(0.04, 0.08);
            b.g.prism(P3::new(x, y, z), r, h, 10, false, m, id);
            b.objects.push(SceneObject {
                id,
                class: class_id,
                class_name: "otherprop".into(),
                obb: OrientedBox {
                    center: [x as f64, y as f64, (z + h / 2.0) as f64],
                    half_extents: [r as f64, r as f64, h as f64 / 2.0],
                    yaw: 0.0,
                },
            });
        }
        _ => {
            let parts = vec![part(0.0, 0.0, h / 2.0, w / 2.0, d / 2.0, h / 2.0, m)];
            b.add_object(class_id, &parts, x, y, z, yaw);
        }
    }
}

/// Chooses and places the furniture of a room type.
fn furnish(b: &mut Builder, room: RoomType) {
    let (wood, dark, paint, fabric, fabric2) = (
        b.palette.wood,
        b.palette.dark_wood,
        b.palette.paint,
        b.palette.fabric,
        b.palette.fabric2,
    );
    let (white, metal, screen) = (b.palette.white_gloss, b.palette.metal, b.palette.screen);
    let mut supports: Vec<usize> = Vec::new();
    match room {
        RoomType::Bedroom => {
            let double = b.chance(0.7);
            let (bw, bl) = (
                if double {
                    b.range(1.4, 1.8)
                } else {
                    b.range(0.9, 1.0)
                },
                b.range(1.95, 2.1),
            );
            if let Some((x, y, yaw)) = b.spot_against_wall(bw, bl, 1.0, 0.6, false) {
                let frame_h = b.range(0.25, 0.4);
                let parts = vec![
                    part(
                        0.0,
                        0.0,
                        frame_h / 2.0,
                        bw / 2.0,
                        bl / 2.0,
                        frame_h / 2.0,
                        wood,
                    ),
                    part(0.0, -bl / 2.0 + 0.04, 0.5, bw / 2.0, 0.04, 0.5, wood),
                    part(
                        0.0,
                        0.05,
                        frame_h + 0.1,
                        bw / 2.0 - 0.03,
                        bl / 2.0 - 0.08,
                        0.1,
                        fabric,
                    ),
                ];
                b.add_object(class!("bed"), &parts, x, y, 0.0, yaw);
                // Pillows near the headboard.
                let (s, c) = yaw.sin_cos();
                let n_p = if double { 2 } else { 1 };
                for k in 0..n_p {
                    let lx = if n_p == 1 {
                        0.0
                    } else {
                        (k as f32 - 0.5) * bw * 0.5
                    };
                    let ly = -bl / 2.0 + 0.3;
                    let parts = vec![part(
                        0.0,
                        0.0,
                        0.06,
                        bw.min(1.2) / (2.0 * n_p as f32) - 0.04,
                        0.18,
                        0.06,
                        fabric2,
                    )];
                    b.add_object(
                        class!("pillow"),
                        &parts,
                        x + c * lx - s * ly,
                        y + s * lx + c * ly,
                        frame_h + 0.2,
                        yaw,
                    );
                }
                if b.chance(0.5) {
                    let (lx, ly) = (b.range(-0.2, 0.2) * bw, bl * 0.25);
                    let parts = vec![part(0.0, 0.0, 0.04, 0.25, 0.2, 0.04, fabric2)];
                    b.add_object(
                        class!("clothes"),
                        &parts,
                        x + c * lx - s * ly,
                        y + s * lx + c * ly,
                        frame_h + 0.2,
                        yaw + 0.3,
                    );
                }
                // Night stands beside the head of the bed.
                for side in [-1.0f32, 1.0] {
                    let lx = side * (bw / 2.0 + 0.3);
                    let ly = -bl / 2.0 + 0.22;
                    let (nx, ny) = (x + c * lx - s * ly, y + s * lx + c * ly);
                    if b.spot_at(nx, ny, 0.45, 0.4, 0.55, yaw, 1) {
                        let parts = vec![part(0.0, 0.0, 0.275, 0.22, 0.2, 0.275, dark)];
                        let fp = b.add_object(class!("night stand"), &parts, nx, ny, 0.0, yaw);
                        b.add_surface(fp, 0.55, yaw);
                        let si = b.surfaces.len() - 1;
                        if b.chance(0.8) {
                            add_small(b, si, Small::Lamp);
                        }
                        if b.chance(0.4) {
                            add_small(b, si, Small::Books);
                        }
                    }
                }
            }
            place_cabinet(
                b,
                class!("cabinet"),
                (0.9, 1.6),
                0.6,
                (1.8, 2.1),
                wood,
                &mut supports,
            );
            place_cabinet(
                b,
                class!("dresser"),
                (0.9, 1.4),
                0.5,
                (0.75, 1.0),
                paint,
                &mut supports,
            );
            place_extras(
                b,
                &[
                    Extra::Picture,
                    Extra::Picture,
                    Extra::FloorMat,
                    Extra::Bag,
                    Extra::Box,
                    Extra::Mirror,
                    Extra::Chair,
                ],
            );
        }
        RoomType::LivingRoom => {
            let sw = b.range(1.8, 2.4);
            if let Some((x, y, yaw)) = b.spot_against_wall(sw, 0.9, 0.85, 1.2, false) {
                let parts = vec![
                    part(0.0, 0.05, 0.22, sw / 2.0, 0.4, 0.22, fabric),
                    part(0.0, -0.35, 0.45, sw / 2.0, 0.1, 0.4, fabric),
                    part(-sw / 2.0 + 0.08, 0.05, 0.32, 0.08, 0.4, 0.32, fabric),
                    part(sw / 2.0 - 0.08, 0.05, 0.32, 0.08, 0.4, 0.32, fabric),
                ];
                b.add_object(class!("sofa"), &parts, x, y, 0.0, yaw);
                let (s, c) = yaw.sin_cos();
                for k in 0..b.rng.below(3) + 1 {
                    let lx = (k as f32 - 1.0) * sw * 0.3;
                    let ly = -0.18;
                    let parts = vec![part(0.0, 0.0, 0.18, 0.2, 0.07, 0.18, fabric2)];
                    b.add_object(
                        class!("pillow"),
                        &parts,
                        x + c * lx - s * ly,
                        y + s * lx + c * ly,
                        0.44,
                        yaw,
                    );
                }
                // Coffee table in front.
                let (lx, ly) = (0.0, 0.45 + 0.55);
                let (tx, ty) = (x + c * lx - s * ly, y + s * lx + c * ly);
                let (tw, td) = (b.range(0.9, 1.2), b.range(0.5, 0.7));
                if b.spot_at(tx, ty, tw, td, 0.45, yaw, 1) {
                    let fp = b.add_object(
                        class!("table"),
                        &table_parts(tw, td, 0.42, 0.04, 0.04, wood),
                        tx,
                        ty,
                        0.0,
                        yaw,
                    );
                    b.add_surface(fp, 0.42, yaw);
                    supports.push(b.surfaces.len() - 1);
                }
            }
            if let Some((x, y, yaw)) = b.spot_against_wall(1.4, 0.45, 0.5, 0.5, false) {
                let fp = b.add_object(
                    class!("cabinet"),
                    &[part(0.0, 0.0, 0.25, 0.7, 0.22, 0.25, dark)],
                    x,
                    y,
                    0.0,
                    yaw,
                );
                b.add_surface(fp, 0.5, yaw);
                let si = b.surfaces.len() - 1;
                add_small(b, si, Small::Television);
                add_small(b, si, Small::OtherProp);
            }
            place_bookshelf(b, &mut supports);
            place_extras(
                b,
                &[
                    Extra::Chair,
                    Extra::Picture,
                    Extra::Picture,
                    Extra::FloorMat,
                    Extra::OtherFurniture,
                    Extra::LampFloor,
                    Extra::Shelves,
                ],
            );
        }
        RoomType::DiningRoom | RoomType::Kitchen => {
            if room == RoomType::Kitchen {
                // A counter run along a wall with base cabinets, sink and wall cabinets.
                let cw = b.range(1.8, 3.0);
                if let Some((x, y, yaw)) = b.spot_against_wall(cw, 0.62, 0.92, 0.9, true) {
                    let parts = vec![part(0.0, 0.0, 0.43, cw / 2.0, 0.29, 0.43, paint)];
                    b.add_object(class!("cabinet"), &parts, x, y, 0.0, yaw);
                    let top = vec![part(
                        0.0,
                        0.01,
                        0.02,
                        cw / 2.0,
                        0.31,
                        0.02,
                        b.palette.glass_frame,
                    )];
                    let fp = b.add_object(class!("counter"), &top, x, y, 0.86, yaw);
                    b.add_surface(fp, 0.9, yaw);
                    let si = b.surfaces.len() - 1;
                    let (s, c) = yaw.sin_cos();
                    let lx = b.range(-0.3, 0.3) * cw;
                    let sink = vec![part(0.0, 0.0, 0.0, 0.3, 0.22, 0.012, metal)];
                    b.add_object(class!("sink"), &sink, x + c * lx, y + s * lx, 0.9, yaw);
                    add_small(b, si, Small::Box);
                    add_small(b, si, Small::OtherProp);
                    add_small(b, si, Small::Towel);
                    // Wall cabinets.
                    let (s2, c2) = (s, c);
                    let ly = -0.29 + 0.18;
                    let parts = vec![part(0.0, 0.0, 0.35, cw / 2.0 - 0.05, 0.17, 0.35, paint)];
                    b.add_object(
                        class!("cabinet"),
                        &parts,
                        x - s2 * ly,
                        y + c2 * ly,
                        1.45,
                        yaw,
                    );
                }
                if let Some((x, y, yaw)) = b.spot_against_wall(0.75, 0.72, 1.8, 0.8, true) {
                    let parts = vec![
                        part(0.0, 0.0, 0.9, 0.37, 0.35, 0.9, metal),
                        part(0.3, 0.37, 1.1, 0.015, 0.02, 0.25, white),
                    ];
                    b.add_object(class!("refrigerator"), &parts, x, y, 0.0, yaw);
                }
            } else {
                place_cabinet(
                    b,
                    class!("cabinet"),
                    (1.0, 1.6),
                    0.45,
                    (0.8, 1.9),
                    dark,
                    &mut supports,
                );
            }
            // Table with chairs.
            let (tw, td) = if room == RoomType::Kitchen {
                (b.range(0.8, 1.2), b.range(0.7, 0.8))
            } else {
                (b.range(1.4, 1.9), b.range(0.8, 1.0))
            };
            if let Some((x, y, yaw)) = b.spot_in_middle(tw, td, 0.75, 0.65) {
                let fp = b.add_object(
                    class!("table"),
                    &table_parts(tw, td, 0.75, 0.04, 0.05, wood),
                    x,
                    y,
                    0.0,
                    yaw,
                );
                b.add_surface(fp, 0.75, yaw);
                supports.push(b.surfaces.len() - 1);
                let (s, c) = yaw.sin_cos();
                let per_side = if tw > 1.3 { 2 } else { 1 };
                for side in [-1.0f32, 1.0] {
                    for k in 0..per_side {
                        let lx = if per_side == 1 {
                            0.0
                        } else {
                            (k as f32 - 0.5) * tw * 0.5
                        };
                        let ly = side * (td / 2.0 + 0.25);
                        let (cx, cy) = (x + c * lx - s * ly, y + s * lx + c * ly);
                        let chair_yaw = if side < 0.0 { yaw } else { yaw + PI };
                        if b.spot_at(cx, cy, 0.45, 0.45, 0.9, chair_yaw, 1) {
                            b.add_object(
                                class!("chair"),
                                &chair_parts(wood, fabric),
                                cx,
                                cy,
                                0.0,
                                chair_yaw,
                            );
                        }
                    }
                }
            }
            place_extras(
                b,
                &[
                    Extra::Picture,
                    Extra::Shelves,
                    Extra::LampFloor,
                    Extra::Box,
                    Extra::OtherPropFloor,
                ],
            );
        }
        RoomType::Office | RoomType::Study => {
            let n_desks = if room == RoomType::Office {
                1 + b.rng.below(2)
            } else {
                1
            };
            for _ in 0..n_desks {
                let dw = b.range(1.2, 1.6);
                if let Some((x, y, yaw)) = b.spot_against_wall(dw, 0.65, 0.75, 0.8, false) {
                    let top = if b.chance(0.5) { wood } else { white };
                    let fp = b.add_object(
                        class!("desk"),
                        &table_parts(dw, 0.65, 0.75, 0.03, 0.04, top),
                        x,
                        y,
                        0.0,
                        yaw,
                    );
                    b.add_surface(fp, 0.75, yaw);
                    let si = b.surfaces.len() - 1;
                    add_small(b, si, Small::Television);
                    add_small(b, si, Small::Paper);
                    add_small(b, si, Small::Paper);
                    if b.chance(0.6) {
                        add_small(b, si, Small::Lamp);
                    }
                    add_small(b, si, Small::Books);
                    let (s, c) = yaw.sin_cos();
                    let ly = 0.55;
                    let (cx, cy) = (x - s * ly, y + c * ly);
                    if b.spot_at(cx, cy, 0.5, 0.5, 0.95, yaw + PI, 1) {
                        b.add_object(
                            class!("chair"),
                            &chair_parts(metal, screen),
                            cx,
                            cy,
                            0.0,
                            yaw + PI,
                        );
                    }
                }
            }
            place_bookshelf(b, &mut supports);
            if room == RoomType::Study && b.chance(0.6) {
                place_bookshelf(b, &mut supports);
            }
            if room == RoomType::Office {
                if let Some((wi, s)) = b.spot_on_wall(1.5, 1.0, 1.0) {
                    let parts = vec![part(0.0, 0.0, 0.5, 0.75, 0.01, 0.5, white)];
                    b.mount(class!("whiteboard"), wi, s, 1.0, 1.5, 1.0, 0.02, parts);
                }
                place_cabinet(
                    b,
                    class!("cabinet"),
                    (0.5, 0.9),
                    0.5,
                    (0.7, 1.3),
                    paint,
                    &mut supports,
                );
            }
            place_extras(
                b,
                &[
                    Extra::Picture,
                    Extra::Box,
                    Extra::Box,
                    Extra::Bag,
                    Extra::OtherFurniture,
                    Extra::Shelves,
                    Extra::FloorMat,
                ],
            );
        }
        RoomType::Corridor => {
            for _ in 0..1 + b.rng.below(3) {
                place_cabinet(
                    b,
                    class!("cabinet"),
                    (0.4, 0.9),
                    0.45,
                    (0.7, 1.4),
                    paint,
                    &mut supports,
                );
            }
            if b.chance(0.5) {
                place_bookshelf(b, &mut supports);
            }
            if b.chance(0.4)
                && let Some((wi, s)) = b.spot_on_wall(1.2, 0.9, 1.0)
            {
                let parts = vec![part(0.0, 0.0, 0.45, 0.6, 0.01, 0.45, white)];
                b.mount(class!("whiteboard"), wi, s, 1.0, 1.2, 0.9, 0.02, parts);
            }
            // Office corridors: cubicle partitions standing out from a wall.
            if b.chance(0.4) {
                for _ in 0..2 + b.rng.below(3) {
                    let (depth, h) = (b.range(0.5, 0.9), b.range(1.2, 1.7));
                    if let Some((x, y, yaw)) = b.spot_against_wall(0.06, depth, h, 0.3, false) {
                        let parts =
                            vec![part(0.0, 0.0, h / 2.0, 0.03, depth / 2.0, h / 2.0, fabric)];
                        b.add_object(class!("otherstructure"), &parts, x, y, 0.0, yaw);
                    }
                }
            }
            place_extras(
                b,
                &[
                    Extra::Picture,
                    Extra::Picture,
                    Extra::Picture,
                    Extra::OtherPropFloor,
                    Extra::OtherPropFloor,
                    Extra::Box,
                    Extra::OtherFurniture,
                    Extra::Chair,
                    Extra::FloorMat,
                ],
            );
        }
        RoomType::OpenPlan => {
            // A living area and a dining area (or a kitchen) in one space, at times a study
            // corner: each furnishes itself from the free floor the ones before left.
            furnish(b, RoomType::LivingRoom);
            let second = if b.chance(0.5) {
                RoomType::Kitchen
            } else {
                RoomType::DiningRoom
            };
            furnish(b, second);
            if b.chance(0.4) {
                furnish(b, RoomType::Study);
            }
        }
        RoomType::Bathroom => {
            if let Some((x, y, yaw)) = b.spot_against_wall(0.42, 0.68, 0.8, 0.5, false) {
                let parts = vec![
                    part(0.0, 0.05, 0.2, 0.18, 0.26, 0.2, white),
                    part(0.0, 0.0, 0.42, 0.2, 0.3, 0.03, white),
                    part(0.0, -0.27, 0.6, 0.2, 0.08, 0.2, white),
                ];
                b.add_object(class!("toilet"), &parts, x, y, 0.0, yaw);
            }
            if let Some((x, y, yaw)) = b.spot_against_wall(0.8, 0.5, 0.85, 0.6, false) {
                let parts = vec![part(0.0, 0.0, 0.4, 0.4, 0.24, 0.4, paint)];
                b.add_object(class!("cabinet"), &parts, x, y, 0.0, yaw);
                let parts = vec![part(0.0, 0.0, 0.04, 0.28, 0.2, 0.04, white)];
                b.add_object(class!("sink"), &parts, x, y, 0.8, yaw);
                // Mirror above.
                let wall_idx = nearest_wall(b, x, y);
                if let Some(wi) = wall_idx {
                    let s = project_on_wall(&b.walls[wi], x, y);
                    let z0 = 1.15;
                    if z0 + 0.7 < b.height - 0.05 {
                        b.walls[wi].mounted.push([s - 0.3, s + 0.3, z0, z0 + 0.7]);
                        let parts = vec![part(0.0, 0.0, 0.35, 0.3, 0.01, 0.35, b.palette.metal)];
                        b.mount(class!("mirror"), wi, s, z0, 0.6, 0.7, 0.02, parts);
                    }
                }
            }
            if let Some((x, y, yaw)) = b.spot_against_wall(1.6, 0.75, 0.58, 0.5, true) {
                let parts = vec![
                    part(0.0, 0.0, 0.03, 0.8, 0.37, 0.03, white),
                    part(0.0, -0.34, 0.29, 0.8, 0.03, 0.26, white),
                    part(0.0, 0.34, 0.29, 0.8, 0.03, 0.26, white),
                    part(-0.77, 0.0, 0.29, 0.03, 0.37, 0.26, white),
                    part(0.77, 0.0, 0.29, 0.03, 0.37, 0.26, white),
                ];
                b.add_object(class!("bathtub"), &parts, x, y, 0.0, yaw);
                if b.chance(0.7) {
                    let (s, c) = yaw.sin_cos();
                    let ly = 0.36;
                    let top = (b.height - 0.3).min(2.0);
                    let parts = vec![part(
                        0.0,
                        0.0,
                        (top - 0.6) / 2.0,
                        0.55,
                        0.01,
                        (top - 0.6) / 2.0,
                        fabric2,
                    )];
                    b.add_object(
                        class!("shower curtain"),
                        &parts,
                        x - s * ly - c * 0.2,
                        y + c * ly - s * 0.2,
                        0.6,
                        yaw,
                    );
                }
            }
            if let Some((wi, s)) = b.spot_on_wall(0.45, 0.6, 1.0) {
                let parts = vec![part(0.0, 0.0, 0.3, 0.22, 0.02, 0.3, fabric)];
                b.mount(class!("towel"), wi, s, 1.0, 0.45, 0.6, 0.04, parts);
            }
            place_extras(b, &[Extra::FloorMat, Extra::OtherPropFloor, Extra::Shelves]);
        }
    }
    // Something on the supporting surfaces collected above.
    for si in supports {
        for class in [Small::OtherProp, Small::Books, Small::Box, Small::Paper] {
            if b.chance(0.35) {
                add_small(b, si, class);
            }
        }
    }
}

fn chair_parts(frame: u16, seat: u16) -> Vec<Part> {
    let mut p = table_parts(0.44, 0.44, 0.46, 0.05, 0.035, frame);
    p[0].material = seat;
    p.push(part(0.0, -0.2, 0.7, 0.21, 0.02, 0.2, frame));
    p
}

fn nearest_wall(b: &Builder, x: f32, y: f32) -> Option<usize> {
    b.walls
        .iter()
        .enumerate()
        .map(|(i, w)| {
            let d = (x - w.a[0]) * w.inward[0] + (y - w.a[1]) * w.inward[1];
            (i, d)
        })
        .filter(|(i, _)| {
            let s = project_on_wall(&b.walls[*i], x, y);
            s > 0.0 && s < b.walls[*i].length
        })
        .min_by(|a, b| a.1.abs().total_cmp(&b.1.abs()))
        .map(|(i, _)| i)
}

fn project_on_wall(w: &Wall, x: f32, y: f32) -> f32 {
    (x - w.a[0]) * w.dir[0] + (y - w.a[1]) * w.dir[1]
}

fn place_cabinet(
    b: &mut Builder,
    class: u8,
    width: (f32, f32),
    depth: f32,
    height: (f32, f32),
    m: u16,
    supports: &mut Vec<usize>,
) {
    let (w, h) = (b.range(width.0, width.1), b.range(height.0, height.1));
    let corner = b.chance(0.5);
    if let Some((x, y, yaw)) = b.spot_against_wall(w, depth, h, 0.6, corner) {
        let handle = b.palette.metal;
        let parts = vec![
            part(0.0, 0.0, h / 2.0, w / 2.0, depth / 2.0, h / 2.0, m),
            part(0.0, depth / 2.0 + 0.01, h * 0.6, 0.08, 0.01, 0.01, handle),
        ];
        let fp = b.add_object(class, &parts, x, y, 0.0, yaw);
        if h < 1.3 {
            b.add_surface(fp, h, yaw);
            supports.push(b.surfaces.len() - 1);
        }
    }
}

fn place_bookshelf(b: &mut Builder, _supports: &mut [usize]) {
    let (w, h) = (b.range(0.7, 1.0), b.range(1.6, 2.0).min(b.height - 0.2));
    let depth = 0.32;
    let corner = b.chance(0.4);
    if let Some((x, y, yaw)) = b.spot_against_wall(w, depth, h, 0.6, corner) {
        let m = b.palette.wood;
        let shelves = 4 + b.rng.below(2);
        let mut parts = vec![
            part(-w / 2.0 + 0.01, 0.0, h / 2.0, 0.01, depth / 2.0, h / 2.0, m),
            part(w / 2.0 - 0.01, 0.0, h / 2.0, 0.01, depth / 2.0, h / 2.0, m),
            part(
                0.0,
                -depth / 2.0 + 0.005,
                h / 2.0,
                w / 2.0,
                0.005,
                h / 2.0,
                m,
            ),
        ];
        for k in 0..=shelves {
            let z = k as f32 * (h - 0.02) / shelves as f32 + 0.01;
            parts.push(part(0.0, 0.0, z, w / 2.0 - 0.02, depth / 2.0, 0.01, m));
        }
        b.add_object(class!("bookshelf"), &parts, x, y, 0.0, yaw);
        let (s, c) = yaw.sin_cos();
        for k in 0..shelves {
            let z = k as f32 * (h - 0.02) / shelves as f32 + 0.02;
            // Shelf interior as a support rectangle (world AABB).
            let fp = footprint(x - s * 0.01, y + c * 0.01, w - 0.06, depth - 0.06, yaw);
            b.add_surface(fp, z, yaw);
            let si = b.surfaces.len() - 1;
            let n = 3 + b.rng.below(10);
            add_books(b, si, n);
            if b.chance(0.3) {
                add_small(b, si, Small::Box);
            }
        }
    }
}

/// Optional extras of a room: wall art, rugs, bags, boxes, chairs, lamps, shelves.
fn place_extras(b: &mut Builder, kinds: &[Extra]) {
    for &kind in kinds {
        if !b.chance(0.75) {
            continue;
        }
        match kind {
            Extra::Picture => {
                let (w, h) = (b.range(0.35, 1.0), b.range(0.3, 0.8));
                let z0 = b.range(1.2, 1.6);
                if let Some((wi, s)) = b.spot_on_wall(w, h, z0) {
                    let art = b.pick(&b.palette.art.clone());
                    let frame = b.palette.dark_wood;
                    let parts = vec![
                        part(0.0, 0.0, h / 2.0, w / 2.0, 0.012, h / 2.0, frame),
                        part(
                            0.0,
                            0.013,
                            h / 2.0,
                            w / 2.0 - 0.03,
                            0.002,
                            h / 2.0 - 0.03,
                            art,
                        ),
                    ];
                    b.mount(class!("picture"), wi, s, z0, w, h, 0.03, parts);
                }
            }
            Extra::Mirror => {
                let (w, h) = (b.range(0.4, 0.7), b.range(0.6, 1.2));
                let z0 = b.range(0.9, 1.2);
                if let Some((wi, s)) = b.spot_on_wall(w, h, z0) {
                    let m = b.palette.metal;
                    let parts = vec![part(0.0, 0.0, h / 2.0, w / 2.0, 0.01, h / 2.0, m)];
                    b.mount(class!("mirror"), wi, s, z0, w, h, 0.02, parts);
                }
            }
            Extra::Shelves => {
                let w = b.range(0.6, 1.2);
                let z0 = b.range(1.2, 1.6);
                if let Some((wi, s)) = b.spot_on_wall(w, 0.6, z0) {
                    let m = b.palette.wood;
                    let parts = vec![
                        part(0.0, 0.0, 0.01, w / 2.0, 0.11, 0.01, m),
                        part(0.0, 0.0, 0.35, w / 2.0, 0.11, 0.01, m),
                    ];
                    b.mount(class!("shelves"), wi, s, z0, w, 0.6, 0.22, parts);
                    let wall = b.walls[wi].clone();
                    let yaw = wall.inward[1].atan2(wall.inward[0]) - FRAC_PI_2;
                    let cx = wall.a[0] + wall.dir[0] * s + wall.inward[0] * 0.112;
                    let cy = wall.a[1] + wall.dir[1] * s + wall.inward[1] * 0.112;
                    for z in [z0 + 0.02, z0 + 0.36] {
                        let fp = footprint(cx, cy, w - 0.04, 0.2, yaw);
                        b.add_surface(fp, z, yaw);
                        let si = b.surfaces.len() - 1;
                        let n = b.rng.below(6);
                        add_books(b, si, n);
                        if b.chance(0.5) {
                            add_small(b, si, Small::OtherProp);
                        }
                    }
                }
            }
            Extra::FloorMat => {
                let (w, d) = (b.range(1.0, 2.0), b.range(0.7, 1.4));
                let (mw, mh) = (b.gw as f32 * GRID, b.gh as f32 * GRID);
                for _ in 0..30 {
                    let (x, y) = (b.range(0.5, mw - 0.5), b.range(0.5, mh - 0.5));
                    let fp = footprint(x, y, w, d, 0.0);
                    // A rug may lie under clearance zones but not under furniture.
                    if b.free(fp, 1) {
                        let m = b.palette.fabric2;
                        let parts = vec![part(0.0, 0.0, 0.005, w / 2.0, d / 2.0, 0.005, m)];
                        b.add_object(class!("floor mat"), &parts, x, y, 0.0, 0.0);
                        break;
                    }
                }
            }
            Extra::Bag | Extra::Box | Extra::OtherPropFloor => {
                let (w, d, h) = match kind {
                    Extra::Bag => (b.range(0.3, 0.45), b.range(0.15, 0.25), b.range(0.3, 0.45)),
                    Extra::Box => (b.range(0.3, 0.6), b.range(0.3, 0.5), b.range(0.2, 0.45)),
                    _ => (0.25, 0.25, b.range(0.3, 0.8)),
                };
                let corner = b.chance(0.5);
                if let Some((x, y, yaw)) = b.spot_against_wall(w, d, h, 0.0, corner) {
                    match kind {
                        Extra::OtherPropFloor => {
                            let iid = b.g.add_instance(40, P3::new(x, y, 0.0), 0.0);
                            let m = b.palette.white_gloss;
                            b.g.prism(P3::new(x, y, 0.0), 0.12, h, 10, false, m, iid);
                            b.objects.push(SceneObject {
                                id: iid,
                                class: 40,
                                class_name: "otherprop".into(),
                                obb: OrientedBox {
                                    center: [x as f64, y as f64, h as f64 / 2.0],
                                    half_extents: [0.12, 0.12, h as f64 / 2.0],
                                    yaw: 0.0,
                                },
                            });
                        }
                        _ => {
                            let m = if kind == Extra::Bag {
                                b.palette.fabric
                            } else {
                                b.palette.cardboard
                            };
                            let parts = vec![part(0.0, 0.0, h / 2.0, w / 2.0, d / 2.0, h / 2.0, m)];
                            b.add_object(
                                if kind == Extra::Bag {
                                    class!("bag")
                                } else {
                                    class!("box")
                                },
                                &parts,
                                x,
                                y,
                                0.0,
                                yaw,
                            );
                        }
                    }
                }
            }
            Extra::Chair => {
                if let Some((x, y, yaw)) = b.spot_against_wall(0.5, 0.5, 0.9, 0.4, true) {
                    let (w, f) = (b.palette.wood, b.palette.fabric);
                    b.add_object(class!("chair"), &chair_parts(w, f), x, y, 0.0, yaw);
                }
            }
            Extra::OtherFurniture => {
                let (w, d, h) = (b.range(0.4, 0.6), b.range(0.4, 0.6), b.range(0.4, 0.5));
                if let Some((x, y, yaw)) = b.spot_in_middle(w, d, h, 0.4) {
                    let m = b.palette.fabric2;
                    let parts = vec![part(0.0, 0.0, h / 2.0, w / 2.0, d / 2.0, h / 2.0, m)];
                    b.add_object(class!("otherfurniture"), &parts, x, y, 0.0, yaw);
                }
            }
            Extra::LampFloor => {
                if let Some((x, y, _)) = b.spot_against_wall(0.4, 0.4, 1.6, 0.0, true) {
                    let iid = b.g.add_instance(class!("lamp"), P3::new(x, y, 0.0), 0.0);
                    let (metal, shade) = (b.palette.metal, b.palette.lamp_shade);
                    b.g.prism(P3::new(x, y, 0.0), 0.15, 0.03, 10, false, metal, iid);
                    b.g.prism(P3::new(x, y, 0.03), 0.015, 1.25, 6, false, metal, iid);
                    b.g.prism(P3::new(x, y, 1.28), 0.18, 0.3, 12, false, shade, iid);
                    b.objects.push(SceneObject {
                        id: iid,
                        class: class!("lamp"),
                        class_name: "lamp".into(),
                        obb: OrientedBox {
                            center: [x as f64, y as f64, 0.79],
                            half_extents: [0.18, 0.18, 0.79],
                            yaw: 0.0,
                        },
                    });
                    b.lights
                        .push(serde_json::json!({"type": "lamp", "instance": iid}));
                }
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn layouts_use_many_classes_and_objects_do_not_intersect() {
        let mut classes = std::collections::BTreeSet::new();
        for seed in 0..40u64 {
            let room = RoomType::ALL[seed as usize % RoomType::ALL.len()];
            let layout = generate(seed, room);
            for o in &layout.objects {
                classes.insert(o.class);
            }
            // Every instance of the geometry is described in scene.json with its class.
            for inst in &layout.geometry.instances {
                let o = layout.objects.iter().find(|o| o.id == inst.id);
                assert!(
                    o.is_some_and(|o| o.class == inst.class),
                    "instance {} undescribed",
                    inst.id
                );
            }
            // Floor-standing furniture footprints must not overlap (2D AABB with a 1 cm slack).
            let standing: Vec<_> = layout
                .objects
                .iter()
                .filter(|o| {
                    let z0 = o.obb.center[2] - o.obb.half_extents[2];
                    z0 < 0.005 && !matches!(o.class, 1 | 2 | 8 | 20 | 16 | 22)
                })
                .collect();
            for (i, a) in standing.iter().enumerate() {
                for bb in &standing[i + 1..] {
                    let ra = aabb(a);
                    let rb = aabb(bb);
                    let overlap = ra[0] < rb[2] - 0.01
                        && ra[2] > rb[0] + 0.01
                        && ra[1] < rb[3] - 0.01
                        && ra[3] > rb[1] + 0.01;
                    assert!(
                        !overlap,
                        "seed {seed}: {} and {} intersect",
                        a.class_name, bb.class_name
                    );
                }
            }
            assert!(
                layout.free.iter().any(|&f| f),
                "seed {seed}: no free floor for cameras"
            );
        }
        assert!(
            classes.len() >= 30,
            "only {} classes used: {classes:?}",
            classes.len()
        );
    }

    fn aabb(o: &SceneObject) -> [f64; 4] {
        let (s, c) = o.obb.yaw.sin_cos();
        let (hx, hy) = (o.obb.half_extents[0], o.obb.half_extents[1]);
        let ex = (c * hx).abs() + (s * hy).abs();
        let ey = (s * hx).abs() + (c * hy).abs();
        [
            o.obb.center[0] - ex,
            o.obb.center[1] - ey,
            o.obb.center[0] + ex,
            o.obb.center[1] + ey,
        ]
    }
}
