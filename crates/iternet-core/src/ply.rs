//! PLY point-cloud I/O (DESIGN §1): `x y z` float, `red green blue` uchar, `label` uchar,
//! optional `nx ny nz` float and `view` uchar; binary little endian by default, ASCII on
//! request. The reader accepts ASCII and both binary byte orders, any numeric property type,
//! extra properties and elements (faces after the vertices are ignored), so clouds written by
//! MeshLab, CloudCompare or Open3D load too.

use crate::atomic::write_atomic;
use crate::cloud::PointCloud;
use crate::error::{CoreError, Result};
use nalgebra::{Point3, Vector3};
use std::io::{BufRead, BufReader, Read, Write};
use std::path::Path;

/// PLY encoding written by [`write_ply`].
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub enum PlyFormat {
    #[default]
    BinaryLittleEndian,
    Ascii,
}

/// Which optional vertex properties a PLY file carried.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub struct PlyFields {
    pub color: bool,
    pub label: bool,
    pub normal: bool,
    pub view: bool,
}

/// Writes `cloud` to `path` atomically.
pub fn write_ply(path: &Path, cloud: &PointCloud, format: PlyFormat) -> Result<()> {
    cloud.check().map_err(|m| CoreError::invalid(path, m))?;
    let io_err = |e: std::io::Error| CoreError::io(path, e);
    write_atomic(path, |w| {
        let mut header = String::from("ply\n");
        header.push_str(match format {
            PlyFormat::BinaryLittleEndian => "format binary_little_endian 1.0\n",
            PlyFormat::Ascii => "format ascii 1.0\n",
        });
        header.push_str("comment written by iternet (NYU-40 labels, metres)\n");
        header.push_str(&format!("element vertex {}\n", cloud.len()));
        header.push_str("property float x\nproperty float y\nproperty float z\n");
        if cloud.normals.is_some() {
            header.push_str("property float nx\nproperty float ny\nproperty float nz\n");
        }
        header.push_str("property uchar red\nproperty uchar green\nproperty uchar blue\n");
        header.push_str("property uchar label\n");
        if cloud.views.is_some() {
            header.push_str("property uchar view\n");
        }
        header.push_str("end_header\n");
        w.write_all(header.as_bytes()).map_err(io_err)?;
        for i in 0..cloud.len() {
            let p = cloud.points[i];
            let c = cloud.colors[i];
            match format {
                PlyFormat::BinaryLittleEndian => {
                    let mut rec = Vec::with_capacity(32);
                    for v in p.coords.iter() {
                        rec.extend_from_slice(&v.to_le_bytes());
                    }
                    if let Some(n) = &cloud.normals {
                        for v in n[i].iter() {
                            rec.extend_from_slice(&v.to_le_bytes());
                        }
                    }
                    rec.extend_from_slice(&c);
                    rec.push(cloud.labels[i]);
                    if let Some(v) = &cloud.views {
                        rec.push(v[i]);
                    }
                    w.write_all(&rec).map_err(io_err)?;
                }
                PlyFormat::Ascii => {
                    let mut line = format!("{} {} {}", p.x, p.y, p.z);
                    if let Some(n) = &cloud.normals {
                        line.push_str(&format!(" {} {} {}", n[i].x, n[i].y, n[i].z));
                    }
                    line.push_str(&format!(" {} {} {} {}", c[0], c[1], c[2], cloud.labels[i]));
                    if let Some(v) = &cloud.views {
                        line.push_str(&format!(" {}", v[i]));
                    }
                    line.push('\n');
                    w.write_all(line.as_bytes()).map_err(io_err)?;
                }
            }
        }
        Ok(())
    })
}

#[derive(Debug, Clone, Copy, PartialEq)]
enum Scalar {
    I8,
    U8,
    I16,
    U16,
    I32,
    U32,
    F32,
    F64,
}

impl Scalar {
    fn parse(s: &str) -> Option<Scalar> {
        Some(match s {
            "char" | "int8" => Scalar::I8,
            "uchar" | "uint8" => Scalar::U8,
            "short" | "int16" => Scalar::I16,
            "ushort" | "uint16" => Scalar::U16,
            "int" | "int32" => Scalar::I32,
            "uint" | "uint32" => Scalar::U32,
            "float" | "float32" => Scalar::F32,
            "double" | "float64" => Scalar::F64,
            _ => return None,
        })
    }
    fn size(self) -> usize {
        match self {
            Scalar::I8 | Scalar::U8 => 1,
            Scalar::I16 | Scalar::U16 => 2,
            Scalar::I32 | Scalar::U32 | Scalar::F32 => 4,
            Scalar::F64 => 8,
        }
    }
    fn is_float(self) -> bool {
        matches!(self, Scalar::F32 | Scalar::F64)
    }
    fn decode(self, b: &[u8], little: bool) -> f64 {
        macro_rules! num {
            ($t:ty, $n:expr) => {{
                let arr: [u8; $n] = b[..$n].try_into().unwrap();
                (if little {
                    <$t>::from_le_bytes(arr)
                } else {
                    <$t>::from_be_bytes(arr)
                }) as f64
            }};
        }
        match self {
            Scalar::I8 => b[0] as i8 as f64,
            Scalar::U8 => b[0] as f64,
            Scalar::I16 => num!(i16, 2),
            Scalar::U16 => num!(u16, 2),
            Scalar::I32 => num!(i32, 4),
            Scalar::U32 => num!(u32, 4),
            Scalar::F32 => num!(f32, 4),
            Scalar::F64 => num!(f64, 8),
        }
    }
}

#[derive(Debug, Clone)]
enum Property {
    Scalar { name: String, ty: Scalar },
    List { count: Scalar, item: Scalar },
}

#[derive(Debug, Clone)]
struct Element {
    name: String,
    count: usize,
    props: Vec<Property>,
}

#[derive(Debug, Clone, Copy, PartialEq)]
enum Encoding {
    Ascii,
    Binary { little: bool },
}

/// Reads a PLY cloud. `x y z` are required; missing colour defaults to grey and a missing
/// label to void, with [`PlyFields`] saying what was present.
pub fn read_ply(path: &Path) -> Result<(PointCloud, PlyFields)> {
    let file = std::fs::File::open(path).map_err(|e| CoreError::io(path, e))?;
    let mut reader = BufReader::new(file);
    let fmt = |m: String| CoreError::format(path, m);

    // --- header ---
    let mut line = String::new();
    let read_line = |reader: &mut BufReader<std::fs::File>, line: &mut String| -> Result<()> {
        line.clear();
        let n = reader.read_line(line).map_err(|e| CoreError::io(path, e))?;
        if n == 0 {
            return Err(CoreError::format(
                path,
                "unexpected end of file in PLY header",
            ));
        }
        Ok(())
    };
    read_line(&mut reader, &mut line)?;
    if line.trim() != "ply" {
        return Err(fmt("not a PLY file (first line is not 'ply')".into()));
    }
    let mut encoding = None;
    let mut elements: Vec<Element> = Vec::new();
    loop {
        read_line(&mut reader, &mut line)?;
        let words: Vec<&str> = line.split_whitespace().collect();
        match words.as_slice() {
            ["end_header"] => break,
            ["format", f, _ver] => {
                encoding = Some(match *f {
                    "ascii" => Encoding::Ascii,
                    "binary_little_endian" => Encoding::Binary { little: true },
                    "binary_big_endian" => Encoding::Binary { little: false },
                    other => return Err(fmt(format!("unknown PLY format '{other}'"))),
                })
            }
            ["element", name, count] => elements.push(Element {
                name: name.to_string(),
                count: count
                    .parse()
                    .map_err(|_| fmt(format!("bad element count '{count}'")))?,
                props: Vec::new(),
            }),
            ["property", "list", c, i, _name] => {
                let (Some(count), Some(item)) = (Scalar::parse(c), Scalar::parse(i)) else {
                    return Err(fmt(format!(
                        "unknown list property types in '{}'",
                        line.trim()
                    )));
                };
                elements
                    .last_mut()
                    .ok_or_else(|| fmt("property before any element".into()))?
                    .props
                    .push(Property::List { count, item });
            }
            ["property", ty, name] => {
                let ty = Scalar::parse(ty)
                    .ok_or_else(|| fmt(format!("unknown property type '{ty}'")))?;
                elements
                    .last_mut()
                    .ok_or_else(|| fmt("property before any element".into()))?
                    .props
                    .push(Property::Scalar {
                        name: name.to_string(),
                        ty,
                    });
            }
            ["comment", ..] | ["obj_info", ..] | [] => {}
            _ => {
                return Err(fmt(format!(
                    "unrecognised PLY header line '{}'",
                    line.trim()
                )));
            }
        }
    }
    let encoding = encoding.ok_or_else(|| fmt("PLY header has no format line".into()))?;
    let vertex_pos = elements
        .iter()
        .position(|e| e.name == "vertex")
        .ok_or_else(|| fmt("PLY has no 'vertex' element".into()))?;

    // Skip elements before the vertices (rare; fixed-size only in binary).
    for el in &elements[..vertex_pos] {
        skip_element(&mut reader, el, encoding, path)?;
    }
    let vertex = &elements[vertex_pos];
    let names: Vec<&str> = vertex
        .props
        .iter()
        .map(|p| match p {
            Property::Scalar { name, .. } => name.as_str(),
            Property::List { .. } => "",
        })
        .collect();
    let find = |cands: &[&str]| cands.iter().find_map(|c| names.iter().position(|n| n == c));
    let missing: Vec<&str> = ["x", "y", "z"]
        .into_iter()
        .filter(|n| find(&[n]).is_none())
        .collect();
    if !missing.is_empty() {
        return Err(fmt(format!(
            "PLY vertex element lacks required properties: {}",
            missing.join(", ")
        )));
    }
    let ix = [
        find(&["x"]).unwrap(),
        find(&["y"]).unwrap(),
        find(&["z"]).unwrap(),
    ];
    let ic = [
        find(&["red", "r", "diffuse_red"]),
        find(&["green", "g", "diffuse_green"]),
        find(&["blue", "b", "diffuse_blue"]),
    ];
    let color_present = ic.iter().all(|c| c.is_some());
    let il = find(&["label", "semantic", "class"]);
    let inn = [find(&["nx"]), find(&["ny"]), find(&["nz"])];
    let normal_present = inn.iter().all(|c| c.is_some());
    let iv = find(&["view"]);
    let color_is_float = ic
        .first()
        .copied()
        .flatten()
        .map(|i| matches!(&vertex.props[i], Property::Scalar { ty, .. } if ty.is_float()))
        .unwrap_or(false);

    let mut cloud = PointCloud::with_capacity(vertex.count.min(1 << 26));
    let mut normals = normal_present.then(Vec::new);
    let mut views = iv.map(|_| Vec::new());
    let mut values = vec![0f64; vertex.props.len()];
    let mut ascii_line = String::new();
    let mut buf = [0u8; 8];
    for i in 0..vertex.count {
        match encoding {
            Encoding::Ascii => {
                ascii_line.clear();
                let n = reader
                    .read_line(&mut ascii_line)
                    .map_err(|e| CoreError::io(path, e))?;
                if n == 0 {
                    return Err(fmt(format!(
                        "file ends after {i} of {} vertices (truncated)",
                        vertex.count
                    )));
                }
                let mut tokens = ascii_line.split_whitespace();
                for (k, prop) in vertex.props.iter().enumerate() {
                    match prop {
                        Property::Scalar { .. } => {
                            let t = tokens.next().ok_or_else(|| {
                                fmt(format!("vertex {i}: too few values on its line"))
                            })?;
                            values[k] = t
                                .parse()
                                .map_err(|_| fmt(format!("vertex {i}: '{t}' is not a number")))?;
                        }
                        Property::List { .. } => {
                            let n: usize = tokens
                                .next()
                                .and_then(|t| t.parse().ok())
                                .ok_or_else(|| fmt(format!("vertex {i}: bad list length")))?;
                            for _ in 0..n {
                                tokens.next();
                            }
                        }
                    }
                }
            }
            Encoding::Binary { little } => {
                for (k, prop) in vertex.props.iter().enumerate() {
                    match prop {
                        Property::Scalar { ty, .. } => {
                            read_exact(&mut reader, &mut buf[..ty.size()], path, i, vertex.count)?;
                            values[k] = ty.decode(&buf, little);
                        }
                        Property::List { count, item } => {
                            read_exact(
                                &mut reader,
                                &mut buf[..count.size()],
                                path,
                                i,
                                vertex.count,
                            )?;
                            let n = count.decode(&buf, little) as usize;
                            for _ in 0..n {
                                read_exact(
                                    &mut reader,
                                    &mut buf[..item.size()],
                                    path,
                                    i,
                                    vertex.count,
                                )?;
                            }
                        }
                    }
                }
            }
        }
        let p = Point3::new(
            values[ix[0]] as f32,
            values[ix[1]] as f32,
            values[ix[2]] as f32,
        );
        if !p.coords.iter().all(|c| c.is_finite()) {
            return Err(fmt(format!("vertex {i} has a non-finite coordinate")));
        }
        let color = if color_present {
            let scale = if color_is_float { 255.0 } else { 1.0 };
            let c = |j: usize| (values[ic[j].unwrap()] * scale).round().clamp(0.0, 255.0) as u8;
            [c(0), c(1), c(2)]
        } else {
            [128, 128, 128]
        };
        let label = match il {
            Some(k) => {
                let l = values[k];
                if !(0.0..=40.0).contains(&l) {
                    return Err(fmt(format!(
                        "vertex {i}: label {l} is outside NYU-40 ids 0..=40"
                    )));
                }
                l as u8
            }
            None => 0,
        };
        cloud.push(p, color, label);
        if let Some(n) = &mut normals {
            n.push(Vector3::new(
                values[inn[0].unwrap()] as f32,
                values[inn[1].unwrap()] as f32,
                values[inn[2].unwrap()] as f32,
            ));
        }
        if let (Some(v), Some(k)) = (&mut views, iv) {
            v.push(values[k].clamp(0.0, 255.0) as u8);
        }
    }
    cloud.normals = normals;
    cloud.views = views;
    Ok((
        cloud,
        PlyFields {
            color: color_present,
            label: il.is_some(),
            normal: normal_present,
            view: iv.is_some(),
        },
    ))
}

/// Reads a PLY cloud and fails unless it has the requested optional properties (and ≥ 1 point).
pub fn read_ply_requiring(path: &Path, color: bool, label: bool) -> Result<PointCloud> {
    let (cloud, fields) = read_ply(path)?;
    let mut missing = Vec::new();
    if color && !fields.color {
        missing.push("red green blue");
    }
    if label && !fields.label {
        missing.push("label");
    }
    if !missing.is_empty() {
        return Err(CoreError::format(
            path,
            format!(
                "PLY vertex element lacks required properties: {}",
                missing.join(", ")
            ),
        ));
    }
    if cloud.is_empty() {
        return Err(CoreError::invalid(path, "PLY holds no point"));
    }
    Ok(cloud)
}

fn read_exact(
    reader: &mut impl Read,
    buf: &mut [u8],
    path: &Path,
    i: usize,
    count: usize,
) -> Result<()> {
    reader.read_exact(buf).map_err(|e| {
        if e.kind() == std::io::ErrorKind::UnexpectedEof {
            CoreError::format(
                path,
                format!("file ends after {i} of {count} vertices (truncated)"),
            )
        } else {
            CoreError::io(path, e)
        }
    })
}

fn skip_element(
    reader: &mut BufReader<std::fs::File>,
    el: &Element,
    encoding: Encoding,
    path: &Path,
) -> Result<()> {
    let mut buf = [0u8; 8];
    for i in 0..el.count {
        match encoding {
            Encoding::Ascii => {
                let mut l = String::new();
                reader
                    .read_line(&mut l)
                    .map_err(|e| CoreError::io(path, e))?;
            }
            Encoding::Binary { little } => {
                for prop in &el.props {
                    match prop {
                        Property::Scalar { ty, .. } => {
                            read_exact(reader, &mut buf[..ty.size()], path, i, el.count)?
                        }
                        Property::List { count, item } => {
                            read_exact(reader, &mut buf[..count.size()], path, i, el.count)?;
                            let n = count.decode(&buf, little) as usize;
                            for _ in 0..n {
                                read_exact(reader, &mut buf[..item.size()], path, i, el.count)?;
                            }
                        }
                    }
                }
            }
        }
    }
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    fn sample() -> PointCloud {
        let mut c = PointCloud::default();
        c.push(Point3::new(0.5, -1.25, 3.0), [255, 0, 7], 1);
        c.push(Point3::new(1e-3, 2.0, -4.5), [1, 2, 3], 40);
        c.normals = Some(vec![
            Vector3::new(0.0, 0.0, 1.0),
            Vector3::new(1.0, 0.0, 0.0),
        ]);
        c.set_view(3);
        c
    }

    #[test]
    fn binary_and_ascii_round_trip() {
        let dir = tempfile::tempdir().unwrap();
        for fmt in [PlyFormat::BinaryLittleEndian, PlyFormat::Ascii] {
            let p = dir.path().join("c.ply");
            write_ply(&p, &sample(), fmt).unwrap();
            let (back, fields) = read_ply(&p).unwrap();
            assert_eq!(back, sample());
            assert!(fields.color && fields.label && fields.normal && fields.view);
        }
    }

    #[test]
    fn foreign_ply_with_doubles_faces_and_float_colours() {
        let dir = tempfile::tempdir().unwrap();
        let p = dir.path().join("o.ply");
        std::fs::write(
            &p,
            "ply\nformat ascii 1.0\nelement vertex 2\nproperty double x\nproperty double y\n\
             property double z\nproperty float red\nproperty float green\nproperty float blue\n\
             element face 1\nproperty list uchar int vertex_indices\nend_header\n\
             1 2 3 1.0 0.5 0\n4 5 6 0 0 1\n3 0 1 0\n",
        )
        .unwrap();
        let (c, fields) = read_ply(&p).unwrap();
        assert_eq!(c.len(), 2);
        assert_eq!(c.colors[0], [255, 128, 0]);
        assert!(fields.color && !fields.label);
        let err = read_ply_requiring(&p, true, true).unwrap_err().to_string();
        assert!(err.contains("label") && err.contains("o.ply"), "{err}");
    }

    #[test]
    fn truncated_and_fieldless_files_fail() {
        let dir = tempfile::tempdir().unwrap();
        let p = dir.path().join("t.ply");
        write_ply(&p, &sample(), PlyFormat::BinaryLittleEndian).unwrap();
        let bytes = std::fs::read(&p).unwrap();
        std::fs::write(&p, &bytes[..bytes.len() - 5]).unwrap();
        let err = read_ply(&p).unwrap_err().to_string();
        assert!(err.contains("truncated"), "{err}");
        std::fs::write(&p, "ply\nformat ascii 1.0\nelement vertex 1\nproperty float x\nproperty float y\nend_header\n1 2\n").unwrap();
        let err = read_ply(&p).unwrap_err().to_string();
        assert!(err.contains("lacks required properties: z"), "{err}");
    }
}
