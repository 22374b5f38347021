//! The NYU-40 label set (DESIGN §1): names, visualisation colours and the standard 13-class
//! grouping. Id `0` is void/unlabelled; ids `1..=40` follow the NYUv2 40-class order.

/// Number of NYU-40 classes (ids 1..=40; 0 is void).
pub const NUM_CLASSES: usize = 40;
/// Number of classes of the 13-class grouping (ids 1..=13; 0 is void).
pub const NUM_CLASSES_13: usize = 13;
/// The void / unlabelled id.
pub const VOID: u8 = 0;

/// Names of ids 0..=40.
pub const NAMES: [&str; NUM_CLASSES + 1] = [
    "void",
    "wall",
    "floor",
    "cabinet",
    "bed",
    "chair",
    "sofa",
    "table",
    "door",
    "window",
    "bookshelf",
    "picture",
    "counter",
    "blinds",
    "desk",
    "shelves",
    "curtain",
    "dresser",
    "pillow",
    "mirror",
    "floor mat",
    "clothes",
    "ceiling",
    "books",
    "refrigerator",
    "television",
    "paper",
    "towel",
    "shower curtain",
    "box",
    "whiteboard",
    "person",
    "night stand",
    "toilet",
    "sink",
    "lamp",
    "bathtub",
    "bag",
    "otherstructure",
    "otherfurniture",
    "otherprop",
];

/// Names of the 13-class grouping, ids 0..=13.
pub const NAMES_13: [&str; NUM_CLASSES_13 + 1] = [
    "void",
    "bed",
    "books",
    "ceiling",
    "chair",
    "floor",
    "furniture",
    "objects",
    "picture",
    "sofa",
    "table",
    "tv",
    "wall",
    "window",
];

/// 13-class id of each NYU-40 id 0..=40 (DESIGN §1; void stays void).
pub const TO_13: [u8; NUM_CLASSES + 1] = [
    0, 12, 5, 6, 1, 4, 9, 10, 12, 13, 6, 8, 6, 13, 10, 6, 13, 6, 7, 7, 5, 7, 3, 2, 6, 11, 7, 7, 7,
    7, 7, 7, 6, 7, 7, 7, 7, 7, 7, 6, 7,
];

/// Visualisation colours of ids 0..=40 (the palette used by the NYUv2/ScanNet tools).
pub const COLORS: [[u8; 3]; NUM_CLASSES + 1] = [
    [0, 0, 0],
    [174, 199, 232],
    [152, 223, 138],
    [31, 119, 180],
    [255, 187, 120],
    [188, 189, 34],
    [140, 86, 75],
    [255, 152, 150],
    [214, 39, 40],
    [197, 176, 213],
    [148, 103, 189],
    [196, 156, 148],
    [23, 190, 207],
    [178, 76, 76],
    [247, 182, 210],
    [66, 188, 102],
    [219, 219, 141],
    [140, 57, 197],
    [202, 185, 52],
    [51, 176, 203],
    [200, 54, 131],
    [92, 193, 61],
    [78, 71, 183],
    [172, 114, 82],
    [255, 127, 14],
    [91, 163, 138],
    [153, 98, 156],
    [140, 153, 101],
    [158, 218, 229],
    [100, 125, 154],
    [178, 127, 135],
    [120, 185, 128],
    [146, 111, 194],
    [44, 160, 44],
    [112, 128, 144],
    [96, 207, 209],
    [227, 119, 194],
    [213, 92, 176],
    [94, 106, 211],
    [82, 84, 163],
    [100, 85, 144],
];

/// Name of a NYU-40 id (`"invalid"` above 40).
pub fn name(id: u8) -> &'static str {
    NAMES.get(id as usize).copied().unwrap_or("invalid")
}

/// Visualisation colour of a NYU-40 id (magenta above 40).
pub fn color(id: u8) -> [u8; 3] {
    COLORS.get(id as usize).copied().unwrap_or([255, 0, 255])
}

/// 13-class id of a NYU-40 id; ids above 40 map to void.
pub fn to13(id: u8) -> u8 {
    TO_13.get(id as usize).copied().unwrap_or(VOID)
}

/// NYU-40 id of a class name (case-insensitive; `_` accepted for spaces).
pub fn id_of(name: &str) -> Option<u8> {
    let wanted = name.trim().to_ascii_lowercase().replace('_', " ");
    NAMES.iter().position(|n| *n == wanted).map(|i| i as u8)
}

/// The id of an exact class name of [`NAMES`] in a constant context: `const CHAIR: u8 =
/// id_const("chair");` does not compile for a name that is not a NYU-40 class, so code that
/// names classes cannot misspell them. At run time use [`id_of`], which returns `None`.
///
/// ```
/// const CHAIR: u8 = iternet_core::labels::id_const("chair");
/// assert_eq!(CHAIR, 5);
/// ```
///
/// ```compile_fail
/// const CHAIR: u8 = iternet_core::labels::id_const("chiar");
/// ```
pub const fn id_const(name: &str) -> u8 {
    let name = name.as_bytes();
    let mut i = 0;
    while i < NAMES.len() {
        let n = NAMES[i].as_bytes();
        if n.len() == name.len() {
            let mut k = 0;
            while k < n.len() && n[k] == name[k] {
                k += 1;
            }
            if k == n.len() {
                return i as u8;
            }
        }
        i += 1;
    }
    panic!("not a NYU-40 class name")
}

/// Classes whose surfaces are planar in indoor scenes; the plane-constraint filter of the
/// registration (DESIGN §4) fits planes to these.
pub const PLANAR: [u8; 10] = [1, 2, 8, 9, 11, 13, 19, 20, 22, 30];

/// The label grouping used for evaluation.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum ClassSet {
    /// NYU-40 ids as stored.
    Nyu40,
    /// The standard 13-class grouping.
    Nyu13,
}

impl ClassSet {
    /// Number of non-void classes.
    pub fn num_classes(self) -> usize {
        match self {
            ClassSet::Nyu40 => NUM_CLASSES,
            ClassSet::Nyu13 => NUM_CLASSES_13,
        }
    }
    /// Maps a stored NYU-40 id into this set.
    pub fn map(self, id: u8) -> u8 {
        match self {
            ClassSet::Nyu40 => id,
            ClassSet::Nyu13 => to13(id),
        }
    }
    /// Class name in this set.
    pub fn name(self, id: u8) -> &'static str {
        match self {
            ClassSet::Nyu40 => name(id),
            ClassSet::Nyu13 => NAMES_13.get(id as usize).copied().unwrap_or("invalid"),
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn grouping_matches_design() {
        // Spot checks against the 13-class names.
        assert_eq!(NAMES_13[to13(id_of("bed").unwrap()) as usize], "bed");
        assert_eq!(
            NAMES_13[to13(id_of("ceiling").unwrap()) as usize],
            "ceiling"
        );
        assert_eq!(NAMES_13[to13(id_of("television").unwrap()) as usize], "tv");
        assert_eq!(NAMES_13[to13(id_of("blinds").unwrap()) as usize], "window");
        assert_eq!(NAMES_13[to13(id_of("door").unwrap()) as usize], "wall");
        assert_eq!(
            NAMES_13[to13(id_of("floor mat").unwrap()) as usize],
            "floor"
        );
        assert_eq!(to13(0), 0);
        assert_eq!(to13(41), 0);
        assert!(TO_13[1..].iter().all(|&c| (1..=13).contains(&c)));
        // Every 13-class id is used.
        for c in 1..=13u8 {
            assert!(TO_13.contains(&c), "13-class id {c} unused");
        }
    }

    #[test]
    fn names_and_colours_are_distinct() {
        let mut names = NAMES.to_vec();
        names.sort();
        names.dedup();
        assert_eq!(names.len(), 41);
        let mut cols = COLORS.to_vec();
        cols.sort();
        cols.dedup();
        assert_eq!(cols.len(), 41);
        assert_eq!(id_of("Night_Stand"), Some(32));
    }
}
