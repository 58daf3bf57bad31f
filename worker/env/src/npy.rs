//! Just enough of the `.npy` format to read the exporter's float64 arrays bit for bit.

use std::path::Path;

use crate::error::{EnvError, Result};

/// A C-order float64 array.
#[derive(Debug, Clone)]
pub struct NpyF64 {
    /// The shape.
    pub shape: Vec<usize>,
    /// The values, row-major.
    pub data: Vec<f64>,
}

/// Read a little-endian float64 C-order `.npy` file (format 1.0 or 2.0).
pub fn read_f64(path: &Path) -> Result<NpyF64> {
    let bytes = std::fs::read(path).map_err(|source| EnvError::Io {
        path: path.into(),
        source,
    })?;
    parse_f64(&bytes).map_err(|why| EnvError::Malformed {
        path: path.into(),
        why,
    })
}

fn parse_f64(bytes: &[u8]) -> std::result::Result<NpyF64, String> {
    if bytes.len() < 10 || &bytes[..6] != b"\x93NUMPY" {
        return Err("not an .npy file".into());
    }
    let (header_len, start) = match bytes[6] {
        1 => (u16::from_le_bytes([bytes[8], bytes[9]]) as usize, 10),
        2 | 3 if bytes.len() >= 12 => (
            u32::from_le_bytes([bytes[8], bytes[9], bytes[10], bytes[11]]) as usize,
            12,
        ),
        v => return Err(format!("unsupported .npy version {v}")),
    };
    let header = std::str::from_utf8(
        bytes
            .get(start..start + header_len)
            .ok_or("truncated header")?,
    )
    .map_err(|_| "header is not text")?;
    if !header.contains("'descr': '<f8'") {
        return Err(format!(
            "expected little-endian float64 ('<f8'), header {header}"
        ));
    }
    if header.contains("'fortran_order': True") {
        return Err("Fortran-order arrays are not supported".into());
    }
    let shape_txt = header
        .split("'shape':")
        .nth(1)
        .and_then(|s| s.split(')').next())
        .map(|s| s.trim().trim_start_matches('('))
        .ok_or("no shape in header")?;
    let shape: Vec<usize> = shape_txt
        .split(',')
        .map(str::trim)
        .filter(|s| !s.is_empty())
        .map(|s| {
            s.parse::<usize>()
                .map_err(|_| format!("bad shape {shape_txt}"))
        })
        .collect::<std::result::Result<_, _>>()?;
    let n: usize = shape.iter().product();
    let body = &bytes[start + header_len..];
    if body.len() != n * 8 {
        return Err(format!(
            "expected {} bytes of data, found {}",
            n * 8,
            body.len()
        ));
    }
    let data = body
        .chunks_exact(8)
        .map(|c| f64::from_le_bytes(c.try_into().expect("BUG: chunks_exact(8) yields 8 bytes")))
        .collect();
    Ok(NpyF64 { shape, data })
}

#[cfg(test)]
mod tests {
    use super::*;

    fn npy(header: &str, data: &[f64]) -> Vec<u8> {
        let mut h = header.to_string();
        while !(10 + h.len() + 1).is_multiple_of(64) {
            h.push(' ');
        }
        h.push('\n');
        let mut out = b"\x93NUMPY\x01\x00".to_vec();
        out.extend((h.len() as u16).to_le_bytes());
        out.extend(h.as_bytes());
        for v in data {
            out.extend(v.to_le_bytes());
        }
        out
    }

    #[test]
    fn reads_2d_arrays_exactly() {
        let vals = [0.1, -2.5e-300, f64::MAX, 3.0, 4.0, 5.0];
        let b = npy(
            "{'descr': '<f8', 'fortran_order': False, 'shape': (2, 3), }",
            &vals,
        );
        let a = parse_f64(&b).unwrap();
        assert_eq!(a.shape, vec![2, 3]);
        assert_eq!(a.data, vals);
    }

    #[test]
    fn rejects_other_dtypes_and_truncation() {
        let b = npy(
            "{'descr': '<f4', 'fortran_order': False, 'shape': (2,), }",
            &[1.0],
        );
        assert!(parse_f64(&b).unwrap_err().contains("float64"));
        let b = npy(
            "{'descr': '<f8', 'fortran_order': False, 'shape': (3,), }",
            &[1.0],
        );
        assert!(parse_f64(&b).unwrap_err().contains("expected 24 bytes"));
        assert!(parse_f64(b"hello").is_err());
    }
}
