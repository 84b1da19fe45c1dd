//! A per-thread byte buffer reused across file reads and writes.
//!
//! Fresh memory costs a page fault per 4 KiB page on first touch, which for a
//! 12 MB frame costs about as much as parsing it. Reading a sequence of frames through
//! one reused buffer touches its pages once. A kept buffer is also memory held for the
//! rest of the run, as large as the largest file: buffers past [`KEEP_MAX`] are freed,
//! so a frame of a million points costs its cloud and not its file besides.

use super::IoError;
use std::cell::RefCell;
use std::io::Read as _;
use std::path::Path;

/// Buffers larger than this are freed after use rather than kept (a 224 × 171 ToF frame
/// is 0.5 MB, a 64-beam lidar sweep 2 MB: kept; a million points of `x y z`: freed).
const KEEP_MAX: usize = 4 << 20;

thread_local! {
    static BUFFER: RefCell<Vec<u8>> = const { RefCell::new(Vec::new()) };
}

/// Runs `f` with this thread's (emptied) buffer, then keeps the buffer for next time.
pub(crate) fn with_buffer<T>(f: impl FnOnce(&mut Vec<u8>) -> T) -> T {
    let mut buf = BUFFER.with(|b| b.take());
    buf.clear();
    let out = f(&mut buf);
    if buf.capacity() <= KEEP_MAX {
        BUFFER.with(|b| *b.borrow_mut() = buf);
    }
    out
}

/// Reads the whole file at `path` and runs `f` on its bytes.
pub(crate) fn with_file<T>(
    path: &Path,
    f: impl FnOnce(&[u8]) -> Result<T, IoError>,
) -> Result<T, IoError> {
    with_buffer(|buf| {
        let mut file = std::fs::File::open(path).map_err(|e| IoError::os(path, e))?;
        let len = file.metadata().map_or(0, |m| m.len() as usize);
        buf.reserve(len.saturating_add(1));
        file.read_to_end(buf).map_err(|e| IoError::os(path, e))?;
        f(buf)
    })
}
