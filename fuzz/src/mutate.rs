//! The mutator: byte flips, interesting bytes, inserts, deletes, duplications, splices and per-target
//! dictionary tokens, with edits aimed at the part of an input its parser reads (a PLY body, a GLB's JSON
//! chunk, a model's header, an API request's body).

use nsdp_geom::Rng;

/// Largest input the mutator builds (the seeds may be larger).
const MAX_LEN: usize = 64 * 1024;

pub(crate) fn dictionary(target: &str) -> Vec<&'static [u8]> {
    let numbers: [&[u8]; 16] = [
        b"0",
        b"-1",
        b"1e39",
        b"-1e400",
        b"1e-50",
        b"nan",
        b"inf",
        b"4294967295",
        b"4294967296",
        b"18446744073709551615",
        b"18446744073709551616",
        b"9223372036854775807",
        b"-9223372036854775808",
        b"0.1",
        b"1.5e308",
        b"340282366920938463463374607431768211456",
    ];
    let json: [&[u8]; 12] = [b"{", b"}", b"[", b"]", b"\"", b",", b":", b"null", b"true", b"\\u0000", b"\\", b" "];
    let mut out: Vec<&'static [u8]> = numbers.to_vec();
    match target {
        "obj" => out.extend([
            b"v " as &[u8],
            b"f ",
            b"/",
            b"//",
            b"\n",
            b"\r",
            b"\t",
            b" ",
            b"#",
            b"vt ",
            b"vn ",
            b"f 1 2 3\n",
            b"f -1 -2 -3\n",
            b"v 1 2 3\n",
            b"\xc3\xa9",
        ]),
        "ply" => out.extend([
            b"ply\n" as &[u8],
            b"format ascii 1.0\n",
            b"format binary_little_endian 1.0\n",
            b"format binary_big_endian 1.0\n",
            b"element vertex ",
            b"element face ",
            b"property float ",
            b"property double ",
            b"property uchar ",
            b"property list uchar int vertex_indices\n",
            b"property list int uint vertex_index\n",
            b"end_header\n",
            b"comment ",
            b" nx\n",
            b"\n",
            b"\xff\xff\xff\x7f",
            b"\x00\x00\x80\x7f",
            b"\x03",
        ]),
        "api" => {
            out.extend(json);
            out.extend([
                b"POST /api/deform\n" as &[u8],
                b"POST /api/export\n",
                b"POST /api/export.obj\n",
                b"POST /api/mesh\n",
                b"GET /api/info\n",
                b"\"session\"",
                b"\"@0\"",
                b"\"@1\"",
                b"\"@2\"",
                b"\"@3\"",
                b"\"method\"",
                b"\"nsdp\"",
                b"\"raw\"",
                b"\"arap\"",
                b"\"harmonic\"",
                b"\"preview\"",
                b"\"handles\"",
                b"\"vertices\"",
                b"\"region\"",
                b"\"offset\"",
                b"\"target\"",
                b"\"sphere\"",
                b"\"space\"",
                b"\"model\"",
                b"[0, 0, 0]",
                b"[143]",
            ]);
        }
        "gltf" => {
            out.extend(json);
            out.extend([
                b"\"accessors\"" as &[u8],
                b"\"bufferView\"",
                b"\"byteOffset\"",
                b"\"byteStride\"",
                b"\"count\"",
                b"\"componentType\"",
                b"5126",
                b"5125",
                b"5123",
                b"5121",
                b"\"VEC3\"",
                b"\"SCALAR\"",
                b"\"indices\"",
                b"\"POSITION\"",
                b"\"NORMAL\"",
                b"\"mode\"",
                b"\"nodes\"",
                b"\"children\"",
                b"\"matrix\"",
                b"\"scale\"",
                b"\"rotation\"",
                b"\"translation\"",
                b"\"skin\"",
                b"\"sparse\"",
                b"\"extensionsRequired\"",
                b"\"KHR_mesh_quantization\"",
                b"\"normalized\"",
                b"\"targets\"",
                b"\"data:application/octet-stream;base64,AAAA\"",
            ]);
        }
        "keys" => {
            out.extend(json);
            out.extend([
                b"\"fps\"" as &[u8],
                b"\"keys\"",
                b"\"time\"",
                b"\"handles\"",
                b"\"space\"",
                b"\"region\"",
                b"\"head\"",
                b"\"vertices\"",
                b"\"offset\"",
                b"[0, 0, 0]",
                b"1000",
                b"0.001",
            ]);
        }
        "handles" => {
            out.extend(json);
            out.extend([
                b"\"space\"" as &[u8],
                b"\"mesh\"",
                b"\"model\"",
                b"\"handles\"",
                b"\"vertices\"",
                b"\"region\"",
                b"\"sphere\"",
                b"\"center\"",
                b"\"radius\"",
                b"\"offset\"",
                b"\"target\"",
                b"\"head\"",
                b"\"tail\"",
                b"\"feet\"",
                b"\"back-right-foot\"",
                b"[0, 0, 0]",
                b"[143]",
                b"{\"vertices\": [1]}",
            ]);
        }
        "refine" => {
            out.extend(json);
            out.extend([
                b"\"method\"" as &[u8],
                b"\"arap\"",
                b"\"none\"",
                b"\"lambda\"",
                b"\"iterations\"",
                b"10000",
                b"10001",
            ]);
        }
        "model" => {
            out.extend(json);
            out.extend([
                b"\"dtype\"" as &[u8],
                b"\"F32\"",
                b"\"F16\"",
                b"\"BF16\"",
                b"\"F64\"",
                b"\"I64\"",
                b"\"shape\"",
                b"\"data_offsets\"",
                b"\"__metadata__\"",
                b"\"nsdp.format\"",
                b"\"nsdp.config\"",
                b"\"nsdp.output\"",
                b"\"nsdp.refine\"",
                b"\\\"",
                b"1000000000",
                b"[]",
                b"[0, 0]",
            ]);
        }
        _ => {}
    }
    out
}

pub(crate) fn mutate(rng: &mut Rng, corpus: &[Vec<u8>], dictionary: &[&[u8]], target: &str) -> Vec<u8> {
    let data = corpus[below(rng, corpus.len())].clone();
    if target == "api" && below(rng, 8) != 0 {
        // Most requests keep their request line and edit the body.
        if let Some(at) = data.iter().position(|&b| b == b'\n') {
            let body = data[at + 1..].to_vec();
            let end = body.len();
            let mut out = data[..=at].to_vec();
            out.extend(mutate_bytes(rng, body, end, corpus, dictionary, target));
            return out;
        }
    }
    if target == "ply" && below(rng, 2) == 0 {
        // Half the inputs keep the header and edit the body, so the edits reach the records.
        let marker = b"end_header\n";
        if let Some(at) = data.windows(marker.len()).position(|w| w == marker) {
            let split = at + marker.len();
            let body = data[split..].to_vec();
            let end = body.len();
            let mut out = data[..split].to_vec();
            out.extend(mutate_bytes(rng, body, end, corpus, dictionary, target));
            return out;
        }
    }
    if target == "gltf" && data.len() >= 20 && &data[..4] == b"glTF" && below(rng, 3) != 0 {
        // Most GLB inputs: edit the JSON chunk alone and write the chunk and file lengths back, so the edit
        // reaches the document instead of failing the container's checks.
        let json_len = u32::from_le_bytes(data[12..16].try_into().expect("4 bytes")) as usize;
        let end = 20usize.saturating_add(json_len).min(data.len());
        let mut json = mutate_bytes(rng, data[20..end].to_vec(), end - 20, corpus, dictionary, target);
        while !json.len().is_multiple_of(4) {
            json.push(b' ');
        }
        let mut out = data[..20].to_vec();
        out[12..16].copy_from_slice(&(json.len() as u32).to_le_bytes());
        out.extend_from_slice(&json);
        out.extend_from_slice(&data[end..]);
        let total = out.len() as u32;
        out[8..12].copy_from_slice(&total.to_le_bytes());
        return out;
    }
    if target != "model" || data.len() < 8 || below(rng, 4) == 0 {
        let end = data.len();
        return mutate_bytes(rng, data, end, corpus, dictionary, target);
    }
    // Model files are mostly tensor bytes. Most inputs: mutate the JSON header alone and write its length back,
    // so the edit reaches the metadata and tensor table instead of failing the length check.
    let n = u64::from_le_bytes(data[..8].try_into().expect("8 bytes"));
    let end = n.saturating_add(8).min(data.len() as u64) as usize;
    if below(rng, 3) == 0 {
        return mutate_bytes(rng, data, end, corpus, dictionary, target);
    }
    let header = mutate_bytes(rng, data[8..end].to_vec(), end - 8, corpus, dictionary, "header");
    let mut out = (header.len() as u64).to_le_bytes().to_vec();
    out.extend_from_slice(&header);
    out.extend_from_slice(&data[end..]);
    out
}

/// Byte-level edits of `data`, most of them before `header_end` (the model's header; else the whole input).
fn mutate_bytes(
    rng: &mut Rng,
    mut data: Vec<u8>,
    header_end: usize,
    corpus: &[Vec<u8>],
    dictionary: &[&[u8]],
    target: &str,
) -> Vec<u8> {
    let rounds = 1 + below(rng, 4) + if below(rng, 8) == 0 { below(rng, 16) } else { 0 };
    for _ in 0..rounds {
        let limit = if below(rng, 10) < 9 { header_end.min(data.len()) } else { data.len() };
        let pos = |rng: &mut Rng, len: usize| if len == 0 { 0 } else { below(rng, len + 1) };
        match below(rng, 9) {
            0 if !data.is_empty() && limit > 0 => {
                let i = below(rng, limit);
                data[i] ^= 1 << below(rng, 8);
            }
            1 if !data.is_empty() && limit > 0 => {
                let i = below(rng, limit);
                const INTERESTING: [u8; 14] =
                    [0, 0xff, 0x7f, 0x80, b'0', b'9', b'-', b'+', b'.', b'e', b'"', b'\n', b' ', b'/'];
                data[i] =
                    if below(rng, 2) == 0 { INTERESTING[below(rng, INTERESTING.len())] } else { rng.next_u64() as u8 };
            }
            2 => {
                let at = pos(rng, limit);
                let n = 1 + below(rng, 8);
                let bytes: Vec<u8> = (0..n).map(|_| rng.next_u64() as u8).collect();
                data.splice(at..at, bytes);
            }
            3 if !data.is_empty() => {
                let at = below(rng, limit.max(1)).min(data.len() - 1);
                let n = (1 + below(rng, 16)).min(data.len() - at);
                data.drain(at..at + n);
            }
            4 if !data.is_empty() => {
                // Duplicate a range somewhere else.
                let a = below(rng, data.len());
                let n = (1 + below(rng, 64)).min(data.len() - a);
                let piece = data[a..a + n].to_vec();
                let at = pos(rng, limit);
                data.splice(at..at, piece);
            }
            5 => {
                // Splice: our head, another input's tail.
                let other = &corpus[below(rng, corpus.len())];
                let a = pos(rng, data.len());
                let b = pos(rng, other.len());
                data.truncate(a);
                data.extend_from_slice(&other[b..]);
            }
            6 | 7 => {
                let token = dictionary[below(rng, dictionary.len())];
                let at = pos(rng, limit);
                if below(rng, 2) == 0 || data.is_empty() {
                    data.splice(at..at, token.iter().copied());
                } else {
                    // Overwrite a run of digits or letters at `at` with the token.
                    let at = at.min(data.len() - 1);
                    let end = data[at..].iter().position(|c| !c.is_ascii_alphanumeric()).map_or(data.len(), |e| at + e);
                    data.splice(at..end.max(at + 1).min(data.len()), token.iter().copied());
                }
            }
            _ => {
                if target == "model" && data.len() >= 8 {
                    // Nudge the header length.
                    let n = u64::from_le_bytes(data[..8].try_into().expect("8 bytes"));
                    let choices = [n.wrapping_add(1), n.wrapping_sub(1), n.wrapping_add(8), 0, u64::MAX, 1 << 40];
                    let v = choices[below(rng, choices.len())];
                    data[..8].copy_from_slice(&v.to_le_bytes());
                } else if !data.is_empty() {
                    data.truncate(below(rng, data.len()));
                }
            }
        }
        data.truncate(MAX_LEN.max(header_end));
    }
    data
}

pub(crate) fn below(rng: &mut Rng, n: usize) -> usize {
    if n == 0 {
        0
    } else {
        (rng.next_u64() % n as u64) as usize
    }
}

pub(crate) fn fnv(bytes: &[u8]) -> u64 {
    bytes.iter().fold(0xcbf2_9ce4_8422_2325u64, |h, &b| (h ^ b as u64).wrapping_mul(0x0100_0000_01b3))
}
