//! The file behind `calibrate`'s streaming pass: every vehicle's aligned frames are
//! appended to one anonymous temporary file ([`boresight_engine::spill`] encodes them) and
//! read back by the final solves, so a long log's frames are on disk, not in memory.
//!
//! One file for all vehicles (blocks of each vehicle interleaved, each vehicle reading
//! its own blocks back by offset) keeps one descriptor however many vehicles there are.
//! The file is made in the system temporary directory (`TMPDIR`) and unlinked at once:
//! it goes away when the command ends, however it ends.

use std::fs::File;
use std::io::Write;

use boresight_engine::spill::{Spill, SpillError};

/// A [`Spill`] in an unlinked temporary file.
#[derive(Debug)]
pub struct FileSpill {
    file: File,
    len: u64,
    /// Reads seek on platforms without positional reads.
    #[cfg(not(unix))]
    read_lock: std::sync::Mutex<()>,
}

impl FileSpill {
    /// A new, empty spill file in the system temporary directory.
    pub fn new() -> std::io::Result<Self> {
        Ok(Self {
            file: tempfile::tempfile()?,
            len: 0,
            #[cfg(not(unix))]
            read_lock: std::sync::Mutex::new(()),
        })
    }
}

impl Spill for FileSpill {
    fn append(&mut self, bytes: &[u8]) -> Result<u64, SpillError> {
        let offset = self.len;
        self.file.write_all(bytes).map_err(SpillError::Write)?;
        self.len += bytes.len() as u64;
        Ok(offset)
    }

    #[cfg(unix)]
    fn read_at(&self, offset: u64, into: &mut [u8]) -> Result<(), SpillError> {
        use std::os::unix::fs::FileExt;
        self.file
            .read_exact_at(into, offset)
            .map_err(SpillError::Read)
    }

    #[cfg(not(unix))]
    fn read_at(&self, offset: u64, into: &mut [u8]) -> Result<(), SpillError> {
        use std::io::{Read, Seek, SeekFrom};
        let _guard = self.read_lock.lock();
        let mut file = &self.file;
        file.seek(SeekFrom::Start(offset))
            .and_then(|_| file.read_exact(into))
            .map_err(SpillError::Read)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn blocks_read_back_by_offset_and_a_read_past_the_end_fails() {
        let mut spill = FileSpill::new().expect("temp file");
        let a = spill.append(&[1u8; 300]).expect("writes");
        let b = spill.append(&[2u8; 100]).expect("writes");
        assert_eq!((a, b), (0, 300));
        let mut back = [0u8; 100];
        spill.read_at(b, &mut back).expect("reads");
        assert_eq!(back, [2u8; 100]);
        spill.read_at(250, &mut back).expect("reads");
        assert_eq!(&back[..50], &[1u8; 50][..]);
        assert_eq!(&back[50..], &[2u8; 50][..]);
        assert!(matches!(
            spill.read_at(350, &mut back),
            Err(SpillError::Read(_))
        ));
    }
}
