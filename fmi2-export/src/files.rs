//! Reading what a caller names, bounded: a regular file (a FIFO would block the open,
//! a device read without end) and at most so many bytes (a small zip can unpack to
//! gigabytes). For the FMUs' resources, an FMU's description, a settings file.

use std::io::Read;
use std::path::Path;

/// `p`'s metadata if it is a regular file (links followed); why not otherwise.
pub fn regular_file(p: &Path) -> Result<std::fs::Metadata, String> {
    let meta = std::fs::metadata(p).map_err(|e| format!("{}: {e}", p.display()))?;
    if meta.is_file() {
        Ok(meta)
    } else {
        Err(format!("{}: not a regular file", p.display()))
    }
}

/// The bytes of `r`, which says it holds `declared` of them, refused above `max`
/// whether the declaration or the reading shows it.
pub fn read_at_most(
    mut r: impl Read,
    declared: u64,
    max: u64,
    what: &str,
) -> Result<Vec<u8>, String> {
    if declared > max {
        return Err(format!("{what}: {declared} bytes, at most {max}"));
    }
    let mut bytes = Vec::new();
    (&mut r)
        .take(max + 1)
        .read_to_end(&mut bytes)
        .map_err(|e| format!("{what}: {e}"))?;
    if bytes.len() as u64 > max {
        return Err(format!("{what}: more than {max} bytes"));
    }
    Ok(bytes)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn bounded_by_the_declaration_and_by_the_reading() {
        assert_eq!(read_at_most(&b"abc"[..], 3, 3, "x").unwrap(), b"abc");
        assert!(read_at_most(&b"abc"[..], 9, 3, "x")
            .unwrap_err()
            .contains("9 bytes"));
        // A declaration that lies is caught by the reading.
        assert!(read_at_most(&b"abcd"[..], 1, 3, "x")
            .unwrap_err()
            .contains("more than 3"));
        assert!(regular_file(Path::new("/dev/null"))
            .unwrap_err()
            .contains("not a regular"));
    }
}
