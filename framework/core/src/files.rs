//! Opening the files a user names: only regular files, and a bound on what is read whole, so
//! that a FIFO, a device or a huge file given by mistake cannot hang a run or exhaust memory.

use std::fs::File;
use std::io::{self, Read};
use std::path::Path;

/// The most a file read whole may hold (graphs, settings, stats, labels, grids): far above any
/// real one, far below what would hurt.
pub const READ_WHOLE_LIMIT: u64 = 64 << 20;

/// Opens `path` for reading if it is a regular file (after symbolic links); a FIFO, device,
/// socket or folder is refused with what it is, before anything blocks on it.
pub fn open_regular(path: &Path) -> io::Result<File> {
    refuse_special(&std::fs::metadata(path)?)?;
    let file = File::open(path)?;
    // Checked again on what was opened, in case the path changed in between.
    refuse_special(&file.metadata()?)?;
    Ok(file)
}

/// The longest line of a file read line by line (CSV): no real row comes near it, and a file
/// with no line breaks cannot grow a row without bound.
pub const LINE_LIMIT: usize = 1 << 20;

/// Opens a regular file to be read line by line; reading fails once a line passes
/// [`LINE_LIMIT`] bytes.
pub fn open_lines(path: &Path) -> io::Result<BoundedLines<File>> {
    Ok(BoundedLines {
        inner: open_regular(path)?,
        line: 0,
        line_number: 1,
    })
}

/// A reader that refuses a line longer than [`LINE_LIMIT`] bytes.
pub struct BoundedLines<R> {
    inner: R,
    /// Bytes of the current line so far, and its number.
    line: usize,
    line_number: u64,
}

impl<R: Read> Read for BoundedLines<R> {
    fn read(&mut self, buf: &mut [u8]) -> io::Result<usize> {
        let n = self.inner.read(buf)?;
        for chunk in buf[..n].split_inclusive(|b| *b == b'\n') {
            if chunk.ends_with(b"\n") {
                self.line = 0;
                self.line_number += 1;
            } else {
                self.line += chunk.len();
            }
        }
        if self.line > LINE_LIMIT {
            return Err(io::Error::new(
                io::ErrorKind::InvalidData,
                format!(
                    "line {} is longer than {} MiB, the most a row may take",
                    self.line_number,
                    LINE_LIMIT >> 20
                ),
            ));
        }
        Ok(n)
    }
}

/// Reads a regular file of at most [`READ_WHOLE_LIMIT`] bytes as UTF-8 text.
pub fn read_text(path: &Path) -> io::Result<String> {
    let bytes = read_bytes(path)?;
    String::from_utf8(bytes).map_err(|e| {
        io::Error::new(
            io::ErrorKind::InvalidData,
            format!(
                "not UTF-8 text (invalid byte at offset {})",
                e.utf8_error().valid_up_to()
            ),
        )
    })
}

/// Reads a regular file of at most [`READ_WHOLE_LIMIT`] bytes.
pub fn read_bytes(path: &Path) -> io::Result<Vec<u8>> {
    let file = open_regular(path)?;
    let mut bytes = Vec::new();
    file.take(READ_WHOLE_LIMIT + 1).read_to_end(&mut bytes)?;
    if bytes.len() as u64 > READ_WHOLE_LIMIT {
        return Err(io::Error::new(
            io::ErrorKind::InvalidData,
            format!(
                "larger than {} MiB, the most read whole; is it the file you meant?",
                READ_WHOLE_LIMIT >> 20
            ),
        ));
    }
    Ok(bytes)
}

fn refuse_special(meta: &std::fs::Metadata) -> io::Result<()> {
    if meta.is_file() {
        return Ok(());
    }
    let what = describe(&meta.file_type());
    Err(io::Error::new(
        io::ErrorKind::InvalidInput,
        format!("it is {what}, not a regular file"),
    ))
}

#[cfg(unix)]
fn describe(kind: &std::fs::FileType) -> &'static str {
    use std::os::unix::fs::FileTypeExt;
    if kind.is_dir() {
        "a folder"
    } else if kind.is_fifo() {
        "a FIFO (named pipe)"
    } else if kind.is_char_device() || kind.is_block_device() {
        "a device"
    } else if kind.is_socket() {
        "a socket"
    } else {
        "a special file"
    }
}

#[cfg(not(unix))]
fn describe(kind: &std::fs::FileType) -> &'static str {
    if kind.is_dir() {
        "a folder"
    } else {
        "a special file"
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn reads_a_regular_file_and_refuses_folders_and_devices() {
        let dir = std::env::temp_dir().join(format!("segflow-files-{}", std::process::id()));
        std::fs::create_dir_all(&dir).unwrap();
        let file = dir.join("a.toml");
        std::fs::write(&file, "x = 1\n").unwrap();
        assert_eq!(read_text(&file).unwrap(), "x = 1\n");
        let e = read_text(&dir).unwrap_err().to_string();
        assert!(e.contains("a folder, not a regular file"), "{e}");
        #[cfg(unix)]
        {
            let e = read_text(Path::new("/dev/zero")).unwrap_err().to_string();
            assert!(e.contains("a device, not a regular file"), "{e}");
        }
        std::fs::write(&file, [b'a', 0xff, b'b']).unwrap();
        let e = read_text(&file).unwrap_err().to_string();
        assert!(
            e.contains("not UTF-8 text (invalid byte at offset 1)"),
            "{e}"
        );
        std::fs::remove_dir_all(&dir).unwrap();
    }

    #[test]
    fn a_line_over_the_limit_is_refused_with_its_number() {
        let text = [b"t,x\n".as_slice(), &vec![b'1'; LINE_LIMIT + 5]].concat();
        let mut reader = BoundedLines {
            inner: text.as_slice(),
            line: 0,
            line_number: 1,
        };
        let e = io::copy(&mut reader, &mut io::sink())
            .unwrap_err()
            .to_string();
        assert!(e.contains("line 2 is longer than 1 MiB"), "{e}");
        let mut ok = BoundedLines {
            inner: b"t,x\n0,1\n".as_slice(),
            line: 0,
            line_number: 1,
        };
        assert_eq!(io::copy(&mut ok, &mut io::sink()).unwrap(), 8);
    }

    #[test]
    fn a_file_over_the_limit_is_refused_without_reading_it_all() {
        let path = std::env::temp_dir().join(format!("segflow-files-big-{}", std::process::id()));
        let file = File::create(&path).unwrap();
        // Sparse: the size is there without the disk.
        file.set_len(READ_WHOLE_LIMIT + 10).unwrap();
        let e = read_bytes(&path).unwrap_err().to_string();
        assert!(e.contains("larger than 64 MiB"), "{e}");
        std::fs::remove_file(&path).unwrap();
    }
}
