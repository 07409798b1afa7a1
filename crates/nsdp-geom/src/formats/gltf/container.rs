//! The glTF file around the JSON: the GLB container (chunks in, chunks out) and the buffers' bytes (the BIN
//! chunk, `data:` URIs in base64, external files next to the input).

use std::path::Path;

use ::gltf::json as gj;

pub(super) const GLB_MAGIC: &[u8; 4] = b"glTF";
pub(super) const CHUNK_JSON: u32 = 0x4E4F_534A;
pub(super) const CHUNK_BIN: u32 = 0x004E_4942;

/// The JSON text and the BIN chunk (if any) of a GLB, or the whole bytes of a `.gltf`.
pub(super) fn split_container(bytes: &[u8]) -> Result<(&[u8], Option<&[u8]>), String> {
    let first = bytes.iter().position(|b| !b.is_ascii_whitespace()).map(|i| bytes[i]);
    let bytes_no_bom = bytes.strip_prefix(b"\xEF\xBB\xBF").unwrap_or(bytes);
    if first == Some(b'{') || bytes_no_bom.first() == Some(&b'{') {
        return Ok((bytes_no_bom, None));
    }
    if !bytes.starts_with(GLB_MAGIC) {
        let head: String = bytes.iter().take(4).map(|&b| if b.is_ascii_graphic() { b as char } else { '.' }).collect();
        return Err(format!("neither glTF JSON nor GLB (magic `{head}`, expected `glTF`)"));
    }
    if bytes.len() < 12 {
        return Err(format!("GLB header truncated ({} bytes)", bytes.len()));
    }
    let version = le_u32(bytes, 4);
    if version != 2 {
        return Err(format!("GLB version {version} (only 2 is supported)"));
    }
    let length = le_u32(bytes, 8) as usize;
    if length > bytes.len() {
        return Err(format!("GLB header says {length} bytes, the file has {}", bytes.len()));
    }
    let data = &bytes[..length];
    let mut at = 12;
    let mut json = None;
    let mut bin = None;
    while at < data.len() {
        if data.len() - at < 8 {
            return Err(format!("GLB chunk header at byte {at} truncated"));
        }
        let len = le_u32(data, at) as usize;
        let kind = le_u32(data, at + 4);
        let start = at + 8;
        if len > data.len() - start {
            return Err(format!("GLB chunk at byte {at} says {len} bytes, only {} remain", data.len() - start));
        }
        let chunk = &data[start..start + len];
        match kind {
            CHUNK_JSON if json.is_none() && at == 12 => json = Some(chunk),
            CHUNK_JSON => return Err("GLB has a second JSON chunk".into()),
            CHUNK_BIN if bin.is_none() => bin = Some(chunk),
            CHUNK_BIN => return Err("GLB has a second BIN chunk".into()),
            _ if at == 12 => return Err("GLB's first chunk is not JSON".into()),
            _ => {} // unknown chunks are skipped (glTF 2.0, GLB chunks)
        }
        at = start + len;
    }
    let json = json.ok_or("GLB has no JSON chunk")?;
    // Some writers pad the JSON with NULs instead of spaces.
    let end = json.iter().rposition(|&b| b != 0).map_or(0, |i| i + 1);
    let json = &json[..end];
    Ok((json.strip_prefix(b"\xEF\xBB\xBF").unwrap_or(json), bin))
}

pub(super) fn le_u32(bytes: &[u8], at: usize) -> u32 {
    u32::from_le_bytes([bytes[at], bytes[at + 1], bytes[at + 2], bytes[at + 3]])
}

/// Every buffer's bytes, cut to its `byteLength`.
pub(super) fn load_buffers(root: &gj::Root, bin: Option<&[u8]>, base: Option<&Path>) -> Result<Vec<Vec<u8>>, String> {
    root.buffers
        .iter()
        .enumerate()
        .map(|(i, buffer)| {
            let mut data = match buffer.uri.as_deref() {
                None => match bin {
                    Some(bin) if i == 0 => bin.to_vec(),
                    _ => return Err(format!("buffer {i} has no uri and is not a GLB BIN chunk")),
                },
                Some(uri) if uri.starts_with("data:") => {
                    decode_data_uri(uri).map_err(|e| format!("buffer {i}: {e}"))?
                }
                Some(uri) => read_external(uri, base).map_err(|e| format!("buffer {i}: {e}"))?,
            };
            let len = usize::try_from(buffer.byte_length.0).unwrap_or(usize::MAX);
            if data.len() < len {
                return Err(format!("buffer {i} holds {} bytes, its byteLength says {len}", data.len()));
            }
            data.truncate(len);
            Ok(data)
        })
        .collect()
}

pub(super) fn decode_data_uri(uri: &str) -> Result<Vec<u8>, String> {
    let comma = uri.find(',').ok_or("data: URI without a comma")?;
    if !uri[..comma].ends_with(";base64") {
        return Err("data: URI is not base64".into());
    }
    base64_decode(&uri[comma + 1..]).ok_or_else(|| "data: URI holds invalid base64".into())
}

pub(super) fn read_external(uri: &str, base: Option<&Path>) -> Result<Vec<u8>, String> {
    let relative = percent_decode(uri).ok_or_else(|| format!("URI `{uri}` is not valid percent-encoded UTF-8"))?;
    let scheme = relative.find(':').is_some_and(|c| !relative[..c].contains('/'));
    if scheme || relative.starts_with('/') || relative.starts_with('\\') {
        return Err(format!("URI `{uri}` is not a relative file path"));
    }
    let base = base.ok_or_else(|| format!("external buffer `{uri}` but no folder to find it in"))?;
    let path = base.join(&relative);
    std::fs::read(&path).map_err(|e| format!("cannot read `{}`: {e}", path.display()))
}

pub(super) fn percent_decode(s: &str) -> Option<String> {
    let b = s.as_bytes();
    let mut out = Vec::with_capacity(b.len());
    let mut i = 0;
    while i < b.len() {
        if b[i] == b'%' {
            let hex = s.get(i + 1..i + 3)?;
            out.push(u8::from_str_radix(hex, 16).ok()?);
            i += 3;
        } else {
            out.push(b[i]);
            i += 1;
        }
    }
    String::from_utf8(out).ok()
}

pub(super) const BASE64: &[u8; 64] = b"ABCDEFGHIJKLMNOPQRSTUVWXYZabcdefghijklmnopqrstuvwxyz0123456789+/";

pub(super) fn base64_decode(text: &str) -> Option<Vec<u8>> {
    let mut out = Vec::with_capacity(text.len() / 4 * 3);
    let (mut acc, mut bits) = (0u32, 0u32);
    let mut padding = false;
    for &c in text.as_bytes() {
        let v = match c {
            b'A'..=b'Z' => c - b'A',
            b'a'..=b'z' => c - b'a' + 26,
            b'0'..=b'9' => c - b'0' + 52,
            b'+' | b'-' => 62,
            b'/' | b'_' => 63,
            b'=' => {
                padding = true;
                continue;
            }
            c if c.is_ascii_whitespace() => continue,
            _ => return None,
        };
        if padding {
            return None;
        }
        acc = (acc << 6) | v as u32;
        bits += 6;
        if bits >= 8 {
            bits -= 8;
            out.push((acc >> bits) as u8);
        }
    }
    Some(out)
}

pub(super) fn base64_encode(bytes: &[u8]) -> String {
    let mut out = String::with_capacity(bytes.len().div_ceil(3) * 4);
    for chunk in bytes.chunks(3) {
        let n =
            (chunk[0] as u32) << 16 | (*chunk.get(1).unwrap_or(&0) as u32) << 8 | *chunk.get(2).unwrap_or(&0) as u32;
        for k in 0..4 {
            if k <= chunk.len() {
                out.push(BASE64[(n >> (18 - 6 * k) & 63) as usize] as char);
            } else {
                out.push('=');
            }
        }
    }
    out
}

// ---------------------------------------------------------------------------------------------------------
// Reading the scene

/// A GLB: header, JSON chunk (padded with spaces), BIN chunk (padded with zeros).
pub(super) fn glb_bytes(json: &[u8], bin: &[u8]) -> Result<Vec<u8>, String> {
    let pad = |n: usize| n.div_ceil(4) * 4;
    let total = 12 + 8 + pad(json.len()) + 8 + pad(bin.len());
    let total32 = u32::try_from(total).map_err(|_| format!("{total} bytes is too large for a GLB (4 GiB)"))?;
    let mut out = Vec::with_capacity(total);
    out.extend_from_slice(GLB_MAGIC);
    out.extend_from_slice(&2u32.to_le_bytes());
    out.extend_from_slice(&total32.to_le_bytes());
    out.extend_from_slice(&(pad(json.len()) as u32).to_le_bytes());
    out.extend_from_slice(&CHUNK_JSON.to_le_bytes());
    out.extend_from_slice(json);
    out.resize(20 + pad(json.len()), b' ');
    out.extend_from_slice(&(pad(bin.len()) as u32).to_le_bytes());
    out.extend_from_slice(&CHUNK_BIN.to_le_bytes());
    out.extend_from_slice(bin);
    out.resize(total, 0);
    Ok(out)
}
