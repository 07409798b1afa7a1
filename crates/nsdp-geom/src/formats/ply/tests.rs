use super::header::*;
use super::read::*;
use super::write::*;
use crate::{Mesh, Point3};

const F: Scalar = Scalar::F32;
const D: Scalar = Scalar::F64;
const UC: Scalar = Scalar::U8;
const I: Scalar = Scalar::I32;

/// A PLY file: `ply`, the format line, `header` (without `end_header`), then `records`, each value written in
/// its type (ascii: one record a line, values as Rust prints them).
fn ply(format: &str, header: &str, records: &[Vec<(Scalar, f64)>]) -> Vec<u8> {
    let mut out = format!("ply\nformat {format} 1.0\n{header}end_header\n").into_bytes();
    for record in records {
        let text: Vec<String> = record
            .iter()
            .map(|&(ty, v)| match ty {
                Scalar::F32 => format!("{}", v as f32),
                Scalar::F64 => format!("{v}"),
                _ => format!("{}", v as i64),
            })
            .collect();
        match format {
            "ascii" => out.extend_from_slice(format!("{}\n", text.join(" ")).as_bytes()),
            _ => {
                for &(ty, v) in record {
                    ty.encode(v, format == "binary_big_endian", &mut out);
                }
            }
        }
    }
    out
}

const FORMATS: [&str; 3] = ["ascii", "binary_little_endian", "binary_big_endian"];

/// A record of a position in floats.
fn xyz(p: Point3) -> Vec<(Scalar, f64)> {
    p.iter().map(|&c| (F, c as f64)).collect()
}

/// A face record: a uchar count, int indices.
fn polygon(indices: &[u32]) -> Vec<(Scalar, f64)> {
    std::iter::once((UC, indices.len() as f64)).chain(indices.iter().map(|&i| (I, i as f64))).collect()
}

const PLAIN: &str = "element vertex 5\nproperty float x\nproperty float y\nproperty float z\n\
                     element face 2\nproperty list uchar int vertex_indices\n";

/// A quad and a triangle: five vertices, the quad triangulated (0, 1, 2), (0, 2, 3).
fn house() -> Mesh {
    Mesh {
        vertices: vec![[0.0, 0.0, 0.0], [1.0, 0.0, 0.0], [1.0, 1.0, 0.0], [0.0, 1.0, 0.0], [0.5, 0.1, 1.25]],
        faces: vec![[0, 1, 2], [0, 2, 3], [2, 1, 4]],
    }
}

fn house_records(vertices: &[Point3]) -> Vec<Vec<(Scalar, f64)>> {
    let mut records: Vec<_> = vertices.iter().map(|&p| xyz(p)).collect();
    records.push(polygon(&[0, 1, 2, 3]));
    records.push(polygon(&[2, 1, 4]));
    records
}

fn moved(vertices: &[Point3]) -> Vec<Point3> {
    vertices.iter().map(|p| [p[0] * 1.5 + 0.1, p[1] - 0.3, p[2] * 0.7 + 2.0]).collect()
}

fn error(bytes: &[u8]) -> String {
    match parse(bytes) {
        Ok(_) => panic!("parsed:\n{}", String::from_utf8_lossy(bytes)),
        Err(message) => message,
    }
}

fn assert_error(bytes: &[u8], expected: &str) {
    let message = error(bytes);
    assert!(message.contains(expected), "`{message}` does not contain `{expected}`");
    assert!(!message.contains('\n'), "`{message}` is not one line");
}

#[test]
fn ascii_and_both_binary_encodings_parse_to_the_same_mesh() {
    let expected = house();
    for format in FORMATS {
        let (mesh, _) = parse(&ply(format, PLAIN, &house_records(&expected.vertices))).unwrap();
        assert_eq!(mesh, expected, "{format}");
    }
}

#[test]
fn polygons_fan_triangulate_in_file_order() {
    let header = "element vertex 6\nproperty double x\nproperty double y\nproperty double z\n\
                  element face 2\nproperty list ushort uint vertex_index\n";
    let mut records: Vec<_> = (0..6).map(|i| vec![(D, i as f64), (D, 0.5), (D, -(i as f64))]).collect();
    let list = |ix: &[u32]| {
        std::iter::once((Scalar::U16, ix.len() as f64))
            .chain(ix.iter().map(|&i| (Scalar::U32, i as f64)))
            .collect::<Vec<_>>()
    };
    records.push(list(&[5, 4, 3, 2, 1]));
    records.push(list(&[0, 1, 2]));
    for format in FORMATS {
        let (mesh, _) = parse(&ply(format, header, &records)).unwrap();
        assert_eq!(mesh.faces, vec![[5, 4, 3], [5, 3, 2], [5, 2, 1], [0, 1, 2]], "{format}");
        assert_eq!(mesh.vertices[3], [3.0, 0.5, -3.0]);
    }
}

/// Vertex colours, uv, a double, a list on vertices, a face property before the list, another element,
/// comments and obj_info.
const RICH: &str = "comment made by hand\nobj_info a test\nelement vertex 5\nproperty uchar red\n\
                    property float x\nproperty float y\nproperty uchar green\nproperty float z\n\
                    property uchar blue\nproperty float u\nproperty float v\nproperty double quality\n\
                    property list uchar short tags\nelement face 2\nproperty uchar flags\n\
                    property list uchar int vertex_indices\nproperty float weight\n\
                    comment between elements\nelement edge 1\nproperty int vertex1\nproperty int vertex2\n";

fn rich_records(vertices: &[Point3]) -> Vec<Vec<(Scalar, f64)>> {
    let mut records: Vec<_> = vertices
        .iter()
        .enumerate()
        .map(|(i, p)| {
            let i = i as f64;
            let mut r = vec![(UC, 10.0 + i), (F, p[0] as f64), (F, p[1] as f64), (UC, 200.0 + i)];
            r.extend([(F, p[2] as f64), (UC, 255.0), (F, 0.1 * i), (F, 1.0 / 3.0), (D, 0.1 + i)]);
            r.push((UC, i % 3.0));
            r.extend((0..(i as usize % 3)).map(|k| (Scalar::I16, -7.0 * k as f64)));
            r
        })
        .collect();
    let mut quad = vec![(UC, 7.0)];
    quad.extend(polygon(&[0, 1, 2, 3]));
    quad.push((F, 0.25));
    let mut tri = vec![(UC, 9.0)];
    tri.extend(polygon(&[2, 1, 4]));
    tri.push((F, -1.5));
    records.extend([quad, tri, vec![(I, 3.0), (I, 4.0)]]);
    records
}

#[test]
fn other_properties_elements_and_comments_survive_while_positions_change() {
    let rest = house();
    let new = moved(&rest.vertices);
    for format in FORMATS {
        let (mesh, source) = parse(&ply(format, RICH, &rich_records(&rest.vertices))).unwrap();
        assert_eq!(mesh, rest, "{format}");
        let written = write_like(&source, &mesh, &new);
        assert_eq!(
            String::from_utf8_lossy(&written),
            String::from_utf8_lossy(&ply(format, RICH, &rich_records(&new))),
            "{format}"
        );
        assert_eq!(parse(&written).unwrap().0.vertices, new, "{format}");
    }
}

#[test]
fn rest_positions_write_the_input_back_byte_for_byte() {
    let ascii = "ply\r\nformat ascii 1.0\r\ncomment odd spacing, CRLF, exponents, normals a little off\r\n\
                 element vertex 4\r\nproperty float x\r\nproperty float y\r\nproperty float z\r\n\
                 property float nx\r\nproperty float ny\r\nproperty float nz\r\nproperty double s\r\n\
                 element face 1\r\nproperty list uchar int vertex_indices\r\nend_header\r\n\
                 0.000000   0.000000e+00 -0 0 0 0.9999 0.10000000000000001\r\n\
                 \t1.0 0 0 0 0.01 1 3\r\n1 1 0 0.0 0 1 3\r\n+0 1.000 0 0 0 1 3\r\n4 0 1 2 3\r\n\r\n";
    let binary = |format| {
        let header = "element vertex 4\nproperty double x\nproperty double y\nproperty double z\n\
                      property float nx\nproperty float ny\nproperty float nz\n\
                      element face 1\nproperty list uchar int vertex_indices\n";
        let mut records: Vec<_> = [[0.0, 0.0, 0.1], [1.0, 0.0, 0.0], [1.0, 1.0, 0.0], [0.0, 1.0, 0.0]]
            .iter()
            .map(|p: &[f64; 3]| {
                let mut r: Vec<_> = p.iter().map(|&c| (D, c)).collect();
                r.extend([(F, 0.01), (F, 0.0), (F, 0.999)]);
                r
            })
            .collect();
        records.push(polygon(&[0, 1, 2, 3]));
        ply(format, header, &records)
    };
    let rich = |format| ply(format, RICH, &rich_records(&house().vertices));
    let files = [ascii.as_bytes().to_vec(), binary(FORMATS[1]), binary(FORMATS[2]), rich(FORMATS[0]), rich(FORMATS[1])];
    for file in files {
        let (mesh, source) = parse(&file).unwrap();
        assert_eq!(write_like(&source, &mesh, &mesh.vertices), file, "{}", String::from_utf8_lossy(&file));
    }
}

/// A unit square in the plane z = 0 with normals (0, 0, 1), in float or double.
fn square(format: &str, normal: Scalar) -> Vec<u8> {
    let n = normal.name();
    let header = format!(
        "element vertex 4\nproperty float x\nproperty float y\nproperty float z\nproperty {n} nx\n\
         property {n} ny\nproperty {n} nz\nelement face 1\nproperty list uchar int vertex_indices\n"
    );
    let mut records: Vec<_> = [[0.0, 0.0, 0.0], [1.0, 0.0, 0.0], [1.0, 1.0, 0.0], [0.0, 1.0, 0.0]]
        .iter()
        .map(|&p| {
            let mut r = xyz(p);
            r.extend([(normal, 0.0), (normal, 0.0), (normal, 1.0)]);
            r
        })
        .collect();
    records.push(polygon(&[0, 1, 2, 3]));
    ply(format, &header, &records)
}

fn normals_of(bytes: &[u8]) -> Vec<Point3> {
    parse(bytes).unwrap().1.rest_normals.unwrap()
}

#[test]
fn normals_follow_the_deformation() {
    for format in FORMATS {
        for ty in [F, D, Scalar::I8] {
            let file = square(format, ty);
            let (mesh, source) = parse(&file).unwrap();
            // A quarter turn about x: (x, y, z) -> (x, -z, y) takes the normal (0, 0, 1) to (0, -1, 0).
            let turned: Vec<Point3> = mesh.vertices.iter().map(|p| [p[0], -p[2], p[1]]).collect();
            let written = write_like(&source, &mesh, &turned);
            assert_eq!(parse(&written).unwrap().0.vertices, turned);
            for n in normals_of(&written) {
                assert!((n[0].abs() + (n[1] + 1.0).abs() + n[2].abs()) < 1e-6, "{format} {ty:?}: {n:?}");
            }
            // Lifted: the normals are unchanged, and so are their bytes.
            let lifted: Vec<Point3> = mesh.vertices.iter().map(|p| [p[0], p[1], p[2] + 2.0]).collect();
            let written = write_like(&source, &mesh, &lifted);
            assert_eq!(normals_of(&written), vec![[0.0, 0.0, 1.0]; 4], "{format} {ty:?}");
            if ty != Scalar::I8 {
                assert_eq!(written.len(), file.len());
            }
            // Collapsed to a point: no area, so the file's normals stay.
            let collapsed = vec![[0.5, 0.5, 0.5]; 4];
            assert_eq!(normals_of(&write_like(&source, &mesh, &collapsed)), vec![[0.0, 0.0, 1.0]; 4]);
        }
    }
}

#[test]
fn integer_positions_are_read_and_written_back_as_float() {
    let header = "element vertex 3\nproperty short x\nproperty uchar y\nproperty int z\nproperty uchar red\n\
                  element face 1\nproperty list uchar int vertex_indices\n";
    let records = vec![
        vec![(Scalar::I16, -3.0), (UC, 0.0), (I, 7.0), (UC, 1.0)],
        vec![(Scalar::I16, 1.0), (UC, 250.0), (I, 0.0), (UC, 2.0)],
        vec![(Scalar::I16, 0.0), (UC, 1.0), (I, -100000.0), (UC, 3.0)],
        polygon(&[0, 1, 2]),
    ];
    for format in FORMATS {
        let file = ply(format, header, &records);
        let (mesh, source) = parse(&file).unwrap();
        assert_eq!(mesh.vertices, vec![[-3.0, 0.0, 7.0], [1.0, 250.0, 0.0], [0.0, 1.0, -100000.0]]);
        let new: Vec<Point3> = mesh.vertices.iter().map(|p| [p[0] + 0.5, p[1], p[2] - 0.25]).collect();
        let written = write_like(&source, &mesh, &new);
        let text = String::from_utf8_lossy(&written);
        assert!(text.contains("property float x\nproperty float y\nproperty float z\nproperty uchar red\n"));
        assert!(text.contains("comment nsdp: vertex x y z were integers, written as float\nend_header\n"));
        let (again, source) = parse(&written).unwrap();
        assert_eq!(again.vertices, new, "{format}");
        assert_eq!(again.faces, mesh.faces);
        // The colour is untouched: written back unchanged, the file stays the same.
        assert_eq!(write_like(&source, &again, &new), written);
        if format == "ascii" {
            assert!(text.ends_with("-2.5 0 6.75 1\n1.5 250 -0.25 2\n0.5 1 -100000.25 3\n3 0 1 2\n"), "{text}");
        }
    }
}

#[test]
fn write_plain_round_trips_bit_exact() {
    let mesh = Mesh {
        vertices: vec![[0.1, -0.0, 1e-30], [3.4e38, -1.17e-38, 1e-45], [-7.25, 123456.79, 0.3]],
        faces: vec![[0, 1, 2], [2, 1, 0]],
    };
    let bytes = write_plain(&mesh);
    assert!(bytes.starts_with(b"ply\nformat binary_little_endian 1.0\nelement vertex 3\n"));
    let (again, source) = parse(&bytes).unwrap();
    let bits = |m: &Mesh| m.vertices.iter().flatten().map(|c| c.to_bits()).collect::<Vec<_>>();
    assert_eq!(bits(&again), bits(&mesh));
    assert_eq!(again.faces, mesh.faces);
    assert_eq!(write_like(&source, &again, &again.vertices), bytes);
}

#[test]
fn new_ascii_values_are_the_shortest_round_trip_text() {
    let (mesh, source) = parse(&ply("ascii", PLAIN, &house_records(&house().vertices))).unwrap();
    let mut new = mesh.vertices.clone();
    new[0] = [0.1, 1e-7, -3.0e20];
    let written = write_like(&source, &mesh, &new);
    let text = String::from_utf8(written.clone()).unwrap();
    assert!(text.contains("end_header\n0.1 0.0000001 -300000000000000000000\n1 0 0\n"), "{text}");
    assert_eq!(parse(&written).unwrap().0.vertices, new);
}

#[test]
fn bytes_after_the_last_element() {
    let rest = house();
    // Binary: tolerated and written back.
    let mut file = ply(FORMATS[1], PLAIN, &house_records(&rest.vertices));
    file.extend_from_slice(b"\0\0junk\n");
    let (mesh, source) = parse(&file).unwrap();
    assert_eq!(mesh, rest);
    let new = moved(&rest.vertices);
    assert!(write_like(&source, &mesh, &new).ends_with(b"\0\0junk\n"));
    // Ascii whitespace: tolerated and written back.
    let mut file = ply("ascii", PLAIN, &house_records(&rest.vertices));
    file.extend_from_slice(b"\n \t\r\n");
    let (mesh, source) = parse(&file).unwrap();
    assert_eq!(write_like(&source, &mesh, &mesh.vertices), file);
    assert!(write_like(&source, &mesh, &new).ends_with(b"3 2 1 4\n\n \t\r\n"));
    // An ascii value: the counts are wrong.
    file.extend_from_slice(b"7\n");
    assert_error(&file, "line 19: `7` after the last element");
}

#[test]
fn names_are_case_exact() {
    let records = house_records(&house().vertices);
    assert_error(&ply("ascii", &PLAIN.replace("vertex 5", "Vertex 5"), &records), "no element `vertex`");
    assert_error(&ply("ascii", &PLAIN.replace("float y", "float Y"), &records), "no property `y`");
    assert_error(&ply("ascii", &PLAIN.replace("face", "Face"), &records), "no element `face`");
    assert_error(&ply("ascii", &PLAIN.replace("_indices", "_Indices"), &records), "no list property");
    assert_error(&ply("ascii", &PLAIN.replace("property float x", "PROPERTY float x"), &records), "keyword");
    assert_error(&ply("Ascii", PLAIN, &records), "unsupported format `Ascii`");
}

#[test]
fn malformed_headers_are_errors() {
    let records = house_records(&house().vertices);
    let good = ply("ascii", PLAIN, &records);
    let text = String::from_utf8(good.clone()).unwrap();
    let with = |from: &str, to: &str| text.replacen(from, to, 1).into_bytes();
    assert_error(b"", "not a PLY file");
    assert_error(b"plyx\nformat ascii 1.0\nend_header\n", "not a PLY file");
    assert_error(b"\x89PNG\r\n\x1a\n", "not a PLY file");
    assert_error(&good[..text.find("property").unwrap()], "no end_header line");
    assert_error(&with("ascii", "binary_middle_endian"), "unsupported format `binary_middle_endian`");
    assert_error(&with("1.0", "2.0"), "header line 2: unsupported PLY version `2.0`");
    assert_error(&with("format ascii 1.0\n", ""), "no format line");
    assert_error(&with("format ascii 1.0\n", "format ascii 1.0\nformat ascii 1.0\n"), "second format line");
    assert_error(&with("float x", "float16 x"), "header line 4: unknown property type `float16`");
    assert_error(&with("list uchar int", "list uchar int24"), "unknown property type `int24`");
    assert_error(&with("list uchar int", "list float int"), "list length type `float` is not an integer");
    assert_error(&with("property float z\n", ""), "element `vertex` has no property `z`");
    assert_error(&with("property float z", "property list uchar float z"), "`z` of element `vertex` is a list");
    assert_error(&with("vertex 5", "vertex -5"), "negative count -5");
    assert_error(&with("vertex 5", "vertex five"), "count `five` is not a number");
    assert_error(&with("ply\n", "ply\nproperty float w\n"), "a property before any element");
    assert_error(&with("float z", "float y"), "two properties `y`");
    assert_error(&with("element face", "element vertex 1\nelement face"), "a second element `vertex`");
    assert_error(&with("end_header", "end_head"), "unknown header keyword `end_head`");
    assert_error(&with("uchar int vertex_indices", "uchar float vertex_indices"), "holds float, not integers");
    assert_error(
        &with("list uchar int vertex_indices", "int vertex_indices"),
        "`vertex_indices` of element `face` is not a list",
    );
}

#[test]
fn missing_faces_are_errors() {
    let vertices = house().vertices;
    let records: Vec<_> = vertices.iter().map(|&p| xyz(p)).collect();
    let only_vertices = "element vertex 5\nproperty float x\nproperty float y\nproperty float z\n";
    assert_error(&ply("ascii", only_vertices, &records), "no element `face`");
    let strips = format!("{only_vertices}element tristrips 1\nproperty list int int vertex_indices\n");
    let mut records = records;
    records.push(vec![(I, 3.0), (I, 0.0), (I, 1.0), (I, 2.0)]);
    assert_error(
        &ply("binary_little_endian", &strips, &records),
        "triangle strips (element `tristrips`) are not supported",
    );
    let no_list = format!("{only_vertices}element face 1\nproperty list uchar int corners\n");
    assert_error(&ply("ascii", &no_list, &records), "element `face` has no list property `vertex_indices`");
}

#[test]
fn malformed_bodies_are_errors() {
    let vertices = house().vertices;
    for format in FORMATS {
        let mut records = house_records(&vertices);
        records[3][1].1 = f64::INFINITY;
        let message = error(&ply(format, PLAIN, &records));
        assert!(message.starts_with("vertex 3") && message.contains("coordinate y = inf is not a finite"), "{message}");
        let mut records = house_records(&vertices);
        records[2][2].1 = f64::NAN;
        assert_error(&ply(format, PLAIN, &records), "coordinate z = NaN");
        let mut records = house_records(&vertices);
        records[6] = polygon(&[2, 1, 5]);
        assert_error(&ply(format, PLAIN, &records), "face 1");
        assert_error(&ply(format, PLAIN, &records), "vertex index 5 is out of range (5 vertices)");
        let mut records = house_records(&vertices);
        records[6] = vec![(UC, 3.0), (I, 0.0), (I, -1.0), (I, 2.0)];
        assert_error(&ply(format, PLAIN, &records), "vertex index -1 is out of range");
        let mut records = house_records(&vertices);
        records[5] = polygon(&[0, 1]);
        assert_error(&ply(format, PLAIN, &records), "face 0");
        assert_error(&ply(format, PLAIN, &records), "a face of 2 vertices; at least 3 are needed");
        let negative = PLAIN.replace("list uchar", "list char");
        let mut records = house_records(&vertices);
        records[6] = vec![(Scalar::I8, -1.0)];
        assert_error(&ply(format, &negative, &records), "face 1");
        assert_error(&ply(format, &negative, &records), "list length -1 is negative");
        // A double too large for a float.
        let doubles = PLAIN.replace("float", "double");
        let mut records: Vec<_> = house_records(&vertices)
            .into_iter()
            .map(|r| r.into_iter().map(|(ty, v)| (if ty == F { D } else { ty }, v)).collect::<Vec<_>>())
            .collect();
        records[4][0].1 = 1e300;
        assert_error(&ply(format, &doubles, &records), "vertex 4");
        assert_error(&ply(format, &doubles, &records), "coordinate x = 1e300 is not a finite float");
    }
    let mut file = ply("ascii", PLAIN, &house_records(&vertices));
    let at = file.len() - 4;
    file[at] = b'x';
    assert_error(&file, "face 1 (line 16): `x` is not a valid int");
    let one_vertex = |x: &str, body: &str| {
        let header = format!(
            "element vertex 1\nproperty {x} x\nproperty float y\nproperty float z\n\
             element face 0\nproperty list uchar int vertex_indices\n"
        );
        [ply("ascii", &header, &[]), body.as_bytes().to_vec()].concat()
    };
    assert_error(&one_vertex("float", "0 0 0.5.5\n"), "vertex 0 (line 10): `0.5.5` is not a valid float");
    assert_error(&one_vertex("uchar", "256 0 0\n"), "`256` is not a valid uchar");
}

#[test]
fn truncated_bodies_are_errors() {
    for format in FORMATS {
        let file = ply(format, PLAIN, &house_records(&house().vertices));
        let header = file.windows(11).position(|w| w == b"end_header\n").unwrap() + 11;
        let cut = if format == "ascii" { file.len() - 3 } else { file.len() - 1 };
        assert_error(&file[..cut], "truncated: the data ends in face 1 of 2");
        assert_error(&file[..header + 5], "truncated: the data ends in vertex");
        // Every prefix is a parse or an error, never a panic.
        for len in 0..file.len() {
            let _ = parse(&file[..len]);
        }
    }
}

#[test]
fn counts_beyond_the_data_do_not_allocate() {
    let huge = "element vertex 4294967295\nproperty float x\nproperty float y\nproperty float z\n\
                element face 18446744073709551615\nproperty list uint int vertex_indices\n\
                element nothing 18446744073709551615\n";
    for format in FORMATS {
        let file = ply(format, huge, &[xyz([0.0; 3])]);
        assert_error(&file, "truncated: the data ends in vertex 1 of 4294967295");
    }
    assert_error(
        &ply("ascii", "element vertex 4294967296\nproperty float x\nproperty float y\nproperty float z\n", &[]),
        "4294967296 vertices; at most 2^32 - 1 are supported",
    );
    // A list length far beyond the bytes left.
    let header = "element vertex 3\nproperty float x\nproperty float y\nproperty float z\n\
                  element face 1\nproperty list uint int vertex_indices\n";
    let mut records: Vec<_> = (0..3).map(|_| xyz([0.0; 3])).collect();
    records.push(vec![(Scalar::U32, 4e9), (I, 0.0), (I, 1.0), (I, 2.0)]);
    for format in FORMATS {
        assert_error(&ply(format, header, &records), "truncated: the data ends in face 0 of 1");
    }
    // Empty elements of any count cost nothing.
    let header = format!("element nothing 18446744073709551615\n{PLAIN}");
    assert_eq!(parse(&ply(FORMATS[1], &header, &house_records(&house().vertices))).unwrap().0, house());
}

#[test]
fn corrupt_bytes_never_panic() {
    for format in FORMATS {
        let file = ply(format, RICH, &rich_records(&house().vertices));
        let new = moved(&house().vertices);
        let mut state = 0x9e37_79b9_7f4a_7c15u64;
        for _ in 0..3000 {
            state = crate::splitmix64(state);
            let mut bad = file.clone();
            for k in 0..1 + (state % 3) as usize {
                let at = ((state >> (8 + 16 * k)) as usize) % bad.len();
                bad[at] = (state >> (4 + k)) as u8;
            }
            if let Ok((mesh, source)) = parse(&bad) {
                let written = write_like(&source, &mesh, &new);
                assert_eq!(parse(&written).map(|(m, _)| m.vertices).ok(), Some(new.clone()));
            }
        }
    }
}

#[test]
fn read_mesh_and_write_go_through_ply() {
    let dir = std::env::temp_dir().join(format!("nsdp-geom-ply-{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    let input = dir.join("in.ply");
    std::fs::write(&input, ply("binary_big_endian", RICH, &rich_records(&house().vertices))).unwrap();
    let (mesh, file) = crate::read_mesh(&input).unwrap();
    assert_eq!(mesh, house());
    let new = moved(&house().vertices);
    let like = dir.join("out.PLY");
    file.write(&like, &mesh, &new).unwrap();
    assert_eq!(std::fs::read(&like).unwrap(), ply("binary_big_endian", RICH, &rich_records(&new)));
    let plain = dir.join("plain.ply");
    crate::write_mesh(&plain, &mesh).unwrap();
    assert_eq!(crate::read_mesh(&plain).unwrap().0, house());
    std::fs::write(&input, b"ply\nformat ascii 1.0\nend_header\n").unwrap();
    let message = crate::read_mesh(&input).unwrap_err().to_string();
    assert!(message.starts_with(&input.display().to_string()) && message.ends_with("no element `vertex`"));
    std::fs::remove_dir_all(&dir).unwrap();
}
