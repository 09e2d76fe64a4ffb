//! Bounds-checked accessor reads. The gltf crate's readers slice buffers without checking, so a
//! malformed file would panic; every read here checks its view and buffer first and says which
//! accessor overruns what. The export reuses [`read_raw`] to gather vertices by index.

use gltf::accessor::{DataType, Dimensions};

/// Bytes of one component of type `t`.
pub fn component_size(t: DataType) -> usize {
    match t {
        DataType::I8 | DataType::U8 => 1,
        DataType::I16 | DataType::U16 => 2,
        DataType::U32 | DataType::F32 => 4,
    }
}

fn slice_of<'a>(view: &gltf::buffer::View, buffers: &'a [Vec<u8>]) -> Result<&'a [u8], String> {
    let buf = buffers
        .get(view.buffer().index())
        .ok_or_else(|| format!("buffer view {} names a missing buffer", view.index()))?;
    let end = view.offset().saturating_add(view.length());
    if end > buf.len() {
        return Err(format!(
            "buffer view {} (bytes {}..{}) overruns buffer {} ({} bytes)",
            view.index(),
            view.offset(),
            end,
            view.buffer().index(),
            buf.len()
        ));
    }
    Ok(&buf[view.offset()..end])
}

/// Element `count` of `size` bytes, `stride` apart from `offset`, all inside `bytes`?
fn check_span(
    bytes: &[u8],
    offset: usize,
    stride: usize,
    size: usize,
    count: usize,
    what: &str,
) -> Result<(), String> {
    if count == 0 {
        return Ok(());
    }
    let need = (count - 1)
        .checked_mul(stride)
        .and_then(|x| x.checked_add(offset))
        .and_then(|x| x.checked_add(size))
        .unwrap_or(usize::MAX);
    if need > bytes.len() {
        return Err(format!(
            "{what} overruns its buffer view ({need} bytes needed, {} available)",
            bytes.len()
        ));
    }
    Ok(())
}

/// The accessor's elements, tightly packed (`accessor.size()` bytes each), sparse entries applied.
pub fn read_raw(acc: &gltf::Accessor, buffers: &[Vec<u8>]) -> Result<Vec<u8>, String> {
    let size = acc.size();
    let count = acc.count();
    let what = format!("accessor {}", acc.index());
    let mut out = vec![0u8; size.checked_mul(count).ok_or("accessor too large")?];
    if let Some(view) = acc.view() {
        let bytes = slice_of(&view, buffers)?;
        let stride = view.stride().unwrap_or(size).max(size);
        check_span(bytes, acc.offset(), stride, size, count, &what)?;
        if stride == size {
            // Tightly packed (most exporters): one copy.
            out.copy_from_slice(&bytes[acc.offset()..acc.offset() + size * count]);
        } else {
            for (i, o) in out.chunks_exact_mut(size).enumerate() {
                let s = acc.offset() + i * stride;
                o.copy_from_slice(&bytes[s..s + size]);
            }
        }
    }
    if let Some(sparse) = acc.sparse() {
        let n = sparse.count();
        let iv = sparse.indices();
        let ibytes = slice_of(&iv.view(), buffers)?;
        let isize = match iv.index_type() {
            gltf::accessor::sparse::IndexType::U8 => 1,
            gltf::accessor::sparse::IndexType::U16 => 2,
            gltf::accessor::sparse::IndexType::U32 => 4,
        };
        check_span(
            ibytes,
            iv.offset(),
            isize,
            isize,
            n,
            &format!("{what} sparse indices"),
        )?;
        let vv = sparse.values();
        let vbytes = slice_of(&vv.view(), buffers)?;
        check_span(
            vbytes,
            vv.offset(),
            size,
            size,
            n,
            &format!("{what} sparse values"),
        )?;
        for k in 0..n {
            let p = iv.offset() + k * isize;
            let idx = match isize {
                1 => ibytes[p] as usize,
                2 => u16::from_le_bytes([ibytes[p], ibytes[p + 1]]) as usize,
                _ => u32::from_le_bytes(ibytes[p..p + 4].try_into().unwrap()) as usize,
            };
            if idx >= count {
                return Err(format!(
                    "{what}: sparse index {idx} past its {count} elements"
                ));
            }
            let s = vv.offset() + k * size;
            out[idx * size..(idx + 1) * size].copy_from_slice(&vbytes[s..s + size]);
        }
    }
    Ok(out)
}

fn dims(d: Dimensions) -> usize {
    d.multiplicity()
}

/// Float components (normalised integers mapped as glTF specifies), `dims` per element.
pub fn read_f32(acc: &gltf::Accessor, buffers: &[Vec<u8>]) -> Result<(Vec<f32>, usize), String> {
    let raw = read_raw(acc, buffers)?;
    let n = dims(acc.dimensions());
    let t = acc.data_type();
    let cs = component_size(t);
    let norm = acc.normalized();
    let convert = |c: &[u8]| match t {
        DataType::F32 => f32::from_le_bytes(c.try_into().unwrap()),
        DataType::U8 if norm => c[0] as f32 / 255.0,
        DataType::U16 if norm => u16::from_le_bytes([c[0], c[1]]) as f32 / 65535.0,
        DataType::I8 if norm => (c[0] as i8 as f32 / 127.0).max(-1.0),
        DataType::I16 if norm => (i16::from_le_bytes([c[0], c[1]]) as f32 / 32767.0).max(-1.0),
        DataType::U8 => c[0] as f32,
        DataType::I8 => c[0] as i8 as f32,
        DataType::U16 => u16::from_le_bytes([c[0], c[1]]) as f32,
        DataType::I16 => i16::from_le_bytes([c[0], c[1]]) as f32,
        DataType::U32 => u32::from_le_bytes(c.try_into().unwrap()) as f32,
    };
    // Floats (nearly every attribute) decoded in one pass the compiler can vectorise.
    let out = if t == DataType::F32 {
        raw.chunks_exact(4)
            .map(|c| f32::from_le_bytes(c.try_into().unwrap()))
            .collect()
    } else {
        raw.chunks_exact(cs).map(convert).collect()
    };
    Ok((out, n))
}

/// Unsigned integer scalars (indices).
pub fn read_u32(acc: &gltf::Accessor, buffers: &[Vec<u8>]) -> Result<Vec<u32>, String> {
    if acc.dimensions() != Dimensions::Scalar {
        return Err(format!("accessor {} is not SCALAR", acc.index()));
    }
    let raw = read_raw(acc, buffers)?;
    Ok(match acc.data_type() {
        DataType::U8 => raw.iter().map(|&b| b as u32).collect(),
        DataType::U16 => raw
            .chunks_exact(2)
            .map(|c| u16::from_le_bytes([c[0], c[1]]) as u32)
            .collect(),
        DataType::U32 => raw
            .chunks_exact(4)
            .map(|c| u32::from_le_bytes(c.try_into().unwrap()))
            .collect(),
        other => return Err(format!("accessor {} has index type {other:?}", acc.index())),
    })
}

#[cfg(test)]
mod accessor_test {
    use super::*;

    /// Three VEC3 floats interleaved 16 bytes apart (a padding float after each), and the same
    /// three packed: both read as the nine floats, each in its place.
    #[test]
    fn strided_and_packed_views_read_alike() {
        let values: Vec<f32> = (0..9).map(|i| i as f32 * 1.5 - 2.0).collect();
        let mut interleaved = Vec::new();
        for v in values.chunks(3) {
            for x in v.iter().chain([&99.0]) {
                interleaved.extend_from_slice(&x.to_le_bytes());
            }
        }
        let packed: Vec<u8> = values.iter().flat_map(|x| x.to_le_bytes()).collect();
        let buffer = [interleaved.clone(), packed.clone()].concat();
        let json = serde_json::json!({
            "asset": {"version": "2.0"},
            "buffers": [{"byteLength": buffer.len()}],
            "bufferViews": [
                {"buffer": 0, "byteOffset": 0, "byteLength": interleaved.len(), "byteStride": 16},
                {"buffer": 0, "byteOffset": interleaved.len(), "byteLength": packed.len()}
            ],
            "accessors": [
                {"bufferView": 0, "componentType": 5126, "count": 3, "type": "VEC3"},
                {"bufferView": 1, "componentType": 5126, "count": 3, "type": "VEC3"}
            ]
        });
        let doc = gltf::Gltf::from_slice(&serde_json::to_vec(&json).unwrap()).unwrap();
        let buffers = [buffer];
        for acc in doc.accessors() {
            assert_eq!(
                read_raw(&acc, &buffers).unwrap(),
                packed,
                "accessor {}",
                acc.index()
            );
            assert_eq!(read_f32(&acc, &buffers).unwrap(), (values.clone(), 3));
        }
    }
}
