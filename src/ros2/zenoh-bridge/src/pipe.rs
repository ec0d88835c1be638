//! The pipe framing shared with `vista::ros2::bridge`: `[u32 little-endian len][u8 index]
//! [payload]`, with `len = 1 + payload length`.

use std::io::{self, BufWriter, ErrorKind, Read, Write};
use std::sync::mpsc::Receiver;

/// stdout: the session is open and everything is declared (payload: the Zenoh id).
pub const READY: u8 = 255;
/// stdin: flush request; stdout: its answer.
pub const FLUSH: u8 = 254;

/// Largest frame accepted on stdin (a 4K RGB image is 25 MB).
const MAX_FRAME: u32 = 256 << 20;

/// The next frame, or None on EOF at a frame boundary.
pub fn read_frame(r: &mut impl Read) -> Result<Option<(u8, Vec<u8>)>, String> {
    let mut len = [0u8; 4];
    let mut got = 0;
    while got < 4 {
        match r.read(&mut len[got..]) {
            Ok(0) if got == 0 => return Ok(None),
            Ok(0) => return Err("stdin: EOF inside a frame header".into()),
            Ok(n) => got += n,
            Err(e) if e.kind() == ErrorKind::Interrupted => {}
            Err(e) => return Err(format!("stdin: {e}")),
        }
    }
    let len = u32::from_le_bytes(len);
    if len == 0 || len > MAX_FRAME {
        return Err(format!(
            "stdin: bad frame length {len} (1 ..= {MAX_FRAME}: index byte + payload)"
        ));
    }
    let mut buf = vec![0u8; len as usize];
    r.read_exact(&mut buf)
        .map_err(|e| format!("stdin: frame of {len} bytes cut short: {e}"))?;
    let index = buf.remove(0);
    Ok(Some((index, buf)))
}

fn write_frame(w: &mut impl Write, index: u8, payload: &[u8]) -> io::Result<()> {
    let len = u32::try_from(payload.len() + 1)
        .map_err(|_| io::Error::new(ErrorKind::InvalidInput, "frame over 4 GiB"))?;
    w.write_all(&len.to_le_bytes())?;
    w.write_all(&[index])?;
    w.write_all(payload)
}

/// The stdout thread: writes every queued frame, flushing whenever the queue is empty. Ends
/// when every sender is gone or stdout is closed.
pub fn write_frames(rx: Receiver<(u8, Vec<u8>)>) {
    let mut out = BufWriter::with_capacity(1 << 16, io::stdout().lock());
    while let Ok((index, payload)) = rx.recv() {
        let mut res = write_frame(&mut out, index, &payload);
        while res.is_ok() {
            match rx.try_recv() {
                Ok((i, p)) => res = write_frame(&mut out, i, &p),
                Err(_) => break,
            }
        }
        if res.and_then(|()| out.flush()).is_err() {
            return;
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn frames() {
        let mut b = Vec::new();
        write_frame(&mut b, 3, b"abc").unwrap();
        write_frame(&mut b, FLUSH, b"").unwrap();
        assert_eq!(&b[..5], &[4, 0, 0, 0, 3]);
        let mut r = &b[..];
        assert_eq!(read_frame(&mut r).unwrap(), Some((3, b"abc".to_vec())));
        assert_eq!(read_frame(&mut r).unwrap(), Some((FLUSH, vec![])));
        assert_eq!(read_frame(&mut r).unwrap(), None);
        assert!(read_frame(&mut &[0u8, 0, 0, 0][..]).is_err());
        assert!(read_frame(&mut &[5u8, 0, 0, 0, 1][..]).is_err());
        assert!(read_frame(&mut &[5u8, 0][..]).is_err());
    }
}
