//! A reader for ROS 1 bags, format v2.0 (what `rosbag record` writes since ROS C-Turtle):
//! records of `header_len, header, data_len, data`, messages stored in chunks that are
//! uncompressed, bz2 or lz4 (frame format).
//!
//! The chunk section is walked front to back instead of through the index at the end, so a
//! bag whose recording was killed (no index, `index_pos = 0`) or that was cut short can still
//! be read up to its last complete chunk when the caller allows it ([`BagOpen::allow_truncated`]).
//! Everything is read through `std::fs::File` (no memory map): pass 1 streams the file once,
//! pass 2 re-reads only the chunks that hold the images it keeps ([`Bag::read_chunk`]).

use std::collections::BTreeMap;
use std::fs::File;
use std::io::{BufReader, Read, Seek, SeekFrom};
use std::path::{Path, PathBuf};

const MAGIC: &[u8] = b"#ROSBAG V2.0\n";
const OP_MSG_DATA: u8 = 0x02;
const OP_BAG_HEADER: u8 = 0x03;
const OP_CHUNK: u8 = 0x05;
const OP_CONNECTION: u8 = 0x07;
/// No single record of a real bag comes near this; a larger length is corruption, refused
/// before it becomes an allocation.
const MAX_RECORD: u64 = 1 << 32;

#[derive(Debug, thiserror::Error)]
pub enum BagError {
    #[error("{path}: {source}")]
    Io {
        path: PathBuf,
        source: std::io::Error,
    },
    #[error("{path}: not a ROS 1 bag (v2.0): it starts with {found:?}, not \"#ROSBAG V2.0\"")]
    NotABag { path: PathBuf, found: String },
    #[error(
        "{path}: truncated: {what} (the file has {len} bytes); pass --allow-truncated to \
         convert the complete chunks before the cut"
    )]
    Truncated {
        path: PathBuf,
        len: u64,
        what: String,
    },
    #[error("{path}: corrupt record at byte {offset}: {message}")]
    Corrupt {
        path: PathBuf,
        offset: u64,
        message: String,
    },
}

/// One connection (a topic with its message type), from its connection record.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct Connection {
    pub id: u32,
    pub topic: String,
    /// ROS message type, e.g. `sensor_msgs/CompressedImage`.
    pub msg_type: String,
}

/// Where a message's bytes are: the chunk's file offset and the byte range inside the
/// decompressed chunk (for messages outside any chunk, `chunk` is None and the range is in
/// the file).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct MessageRef {
    pub chunk: Option<u64>,
    pub start: usize,
    pub len: usize,
}

/// One message as the walk meets it.
pub struct Message<'a> {
    pub conn: u32,
    /// Record (receive) time, nanoseconds.
    pub record_time_ns: i64,
    pub data: &'a [u8],
    pub at: MessageRef,
}

#[derive(Debug, Clone, Copy, Default)]
pub struct BagOpen {
    /// Read an unindexed or cut bag up to its last complete record instead of failing.
    pub allow_truncated: bool,
}

/// What the walk found besides the messages.
#[derive(Debug, Clone, Default)]
pub struct WalkInfo {
    pub chunks: usize,
    /// Set when the bag ended early and `allow_truncated` let the walk stop there.
    pub truncated: Option<String>,
}

pub struct Bag {
    path: PathBuf,
    len: u64,
    /// Byte offset of the index section; 0 for a bag whose recording was never closed.
    index_pos: u64,
    chunk_count: u32,
    pub connections: BTreeMap<u32, Connection>,
    opts: BagOpen,
}

impl Bag {
    /// Open a bag and read its bag header.
    pub fn open(path: &Path, opts: BagOpen) -> Result<Bag, BagError> {
        let io = |source| BagError::Io {
            path: path.to_owned(),
            source,
        };
        let mut f = BufReader::new(File::open(path).map_err(io)?);
        let len = f.get_ref().metadata().map_err(io)?.len();
        let mut magic = vec![0u8; MAGIC.len()];
        let got = read_up_to(&mut f, &mut magic).map_err(io)?;
        if &magic[..got] != MAGIC {
            return Err(BagError::NotABag {
                path: path.to_owned(),
                found: String::from_utf8_lossy(&magic[..got]).into_owned(),
            });
        }
        let mut bag = Bag {
            path: path.to_owned(),
            len,
            index_pos: 0,
            chunk_count: 0,
            connections: BTreeMap::new(),
            opts,
        };
        let at = MAGIC.len() as u64;
        let rec = bag.read_record(&mut f, at)?;
        let Some(rec) = rec else {
            return Err(bag.truncated("the bag header record is incomplete".into()));
        };
        let fields = parse_fields(&rec.header).map_err(|m| bag.corrupt(at, m))?;
        if op(&fields) != Some(OP_BAG_HEADER) {
            return Err(bag.corrupt(at, "the first record is not the bag header".into()));
        }
        bag.index_pos = field_u64(&fields, "index_pos").map_err(|m| bag.corrupt(at, m))?;
        bag.chunk_count = field_u32(&fields, "chunk_count").map_err(|m| bag.corrupt(at, m))?;
        Ok(bag)
    }

    pub fn path(&self) -> &Path {
        &self.path
    }

    /// Walk every message in file order, calling `visit` for each (connection records fill
    /// [`Bag::connections`] as they are met, always before their first message); the first
    /// error `visit` returns ends the walk.
    pub fn walk<E: From<BagError>>(
        &mut self,
        mut visit: impl FnMut(&BTreeMap<u32, Connection>, Message<'_>) -> Result<(), E>,
        mut progress: impl FnMut(u64),
    ) -> Result<WalkInfo, E> {
        let mut info = WalkInfo::default();
        if self.index_pos == 0 || self.index_pos > self.len {
            let what = if self.index_pos == 0 {
                "the recording was not closed: the bag has no index (index_pos = 0)".to_string()
            } else {
                format!(
                    "the index should start at byte {} but the file ends first",
                    self.index_pos
                )
            };
            if !self.opts.allow_truncated {
                return Err(self.truncated(what).into());
            }
            info.truncated = Some(what);
        }
        let io = |source| BagError::Io {
            path: self.path.clone(),
            source,
        };
        let mut f = BufReader::with_capacity(1 << 20, File::open(&self.path).map_err(io)?);
        let mut at = MAGIC.len() as u64;
        f.seek(SeekFrom::Start(at)).map_err(io)?;
        // The bag header, already parsed by `open`.
        let first = self
            .read_record(&mut f, at)?
            .ok_or_else(|| self.truncated("the bag header record is incomplete".into()))?;
        at += first.size;
        let end = if info.truncated.is_some() {
            self.len
        } else {
            self.index_pos
        };
        while at < end {
            let Some(rec) = self.read_record(&mut f, at)? else {
                let what = format!("the record at byte {at} runs past the end of the file");
                if !self.opts.allow_truncated {
                    return Err(self.truncated(what).into());
                }
                info.truncated.get_or_insert(what);
                break;
            };
            let fields = parse_fields(&rec.header).map_err(|m| self.corrupt(at, m))?;
            match op(&fields) {
                Some(OP_CHUNK) => {
                    let data = self.decompress(&fields, rec.data, at)?;
                    self.walk_records(&data, Some(at), &mut visit)?;
                    info.chunks += 1;
                }
                Some(OP_CONNECTION) => self.add_connection(&fields, &rec.data, at)?,
                Some(OP_MSG_DATA) => {
                    let start = (at + rec.size - rec.data.len() as u64) as usize;
                    let msg = self.message(&fields, &rec.data, None, start, at)?;
                    visit(&self.connections, msg)?;
                }
                _ => {} // index data, chunk info: the walk does not need the index
            }
            at += rec.size;
            progress(at);
        }
        if info.truncated.is_none() && info.chunks != self.chunk_count as usize {
            let msg = format!(
                "the bag header announces {} chunks but the chunk section holds {}",
                self.chunk_count, info.chunks
            );
            return Err(self.corrupt(at, msg).into());
        }
        Ok(info)
    }

    /// The decompressed data of the chunk record at `offset` (from a [`MessageRef`]).
    pub fn read_chunk(&self, offset: u64) -> Result<Vec<u8>, BagError> {
        let io = |source| BagError::Io {
            path: self.path.clone(),
            source,
        };
        let mut f = BufReader::new(File::open(&self.path).map_err(io)?);
        f.seek(SeekFrom::Start(offset)).map_err(io)?;
        let rec = self
            .read_record(&mut f, offset)?
            .ok_or_else(|| self.truncated(format!("the chunk at byte {offset} is incomplete")))?;
        let fields = parse_fields(&rec.header).map_err(|m| self.corrupt(offset, m))?;
        if op(&fields) != Some(OP_CHUNK) {
            return Err(self.corrupt(offset, "expected a chunk record".into()));
        }
        self.decompress(&fields, rec.data, offset)
    }

    /// The bytes of one message outside any chunk (`MessageRef::chunk == None`).
    pub fn read_unchunked(&self, at: MessageRef) -> Result<Vec<u8>, BagError> {
        let io = |source| BagError::Io {
            path: self.path.clone(),
            source,
        };
        let mut f = File::open(&self.path).map_err(io)?;
        f.seek(SeekFrom::Start(at.start as u64)).map_err(io)?;
        let mut buf = vec![0u8; at.len];
        f.read_exact(&mut buf).map_err(io)?;
        Ok(buf)
    }

    fn walk_records<E: From<BagError>>(
        &mut self,
        data: &[u8],
        chunk: Option<u64>,
        visit: &mut impl FnMut(&BTreeMap<u32, Connection>, Message<'_>) -> Result<(), E>,
    ) -> Result<(), E> {
        let chunk_at = chunk.unwrap_or(0);
        let mut pos = 0usize;
        while pos < data.len() {
            let bad = |m: String| self.corrupt(chunk_at, format!("inside the chunk: {m}"));
            let (header, data_start, data_len) = split_record(data, pos).map_err(bad)?;
            let fields = parse_fields(header).map_err(|m| self.corrupt(chunk_at, m))?;
            let body = &data[data_start..data_start + data_len];
            match op(&fields) {
                Some(OP_CONNECTION) => self.add_connection(&fields, body, chunk_at)?,
                Some(OP_MSG_DATA) => {
                    let msg = self.message(&fields, body, chunk, data_start, chunk_at)?;
                    visit(&self.connections, msg)?;
                }
                _ => {}
            }
            pos = data_start + data_len;
        }
        Ok(())
    }

    fn message<'a>(
        &self,
        fields: &Fields<'_>,
        data: &'a [u8],
        chunk: Option<u64>,
        start: usize,
        at: u64,
    ) -> Result<Message<'a>, BagError> {
        let conn = field_u32(fields, "conn").map_err(|m| self.corrupt(at, m))?;
        let time = fields
            .get("time")
            .filter(|v| v.len() == 8)
            .ok_or_else(|| self.corrupt(at, "message record without an 8-byte time".into()))?;
        let (sec, nsec) = (le_u32(&time[..4]), le_u32(&time[4..]));
        Ok(Message {
            conn,
            record_time_ns: sec as i64 * 1_000_000_000 + nsec as i64,
            data,
            at: MessageRef {
                chunk,
                start,
                len: data.len(),
            },
        })
    }

    fn add_connection(
        &mut self,
        fields: &Fields<'_>,
        data: &[u8],
        at: u64,
    ) -> Result<(), BagError> {
        let id = field_u32(fields, "conn").map_err(|m| self.corrupt(at, m))?;
        let inner = parse_fields(data).map_err(|m| self.corrupt(at, m))?;
        let text =
            |f: &Fields<'_>, k: &str| f.get(k).map(|v| String::from_utf8_lossy(v).into_owned());
        let topic = text(&inner, "topic")
            .or_else(|| text(fields, "topic"))
            .ok_or_else(|| self.corrupt(at, "connection record without a topic".into()))?;
        let msg_type = text(&inner, "type")
            .ok_or_else(|| self.corrupt(at, format!("connection '{topic}' has no type")))?;
        self.connections.insert(
            id,
            Connection {
                id,
                topic,
                msg_type,
            },
        );
        Ok(())
    }

    fn decompress(&self, fields: &Fields<'_>, data: Vec<u8>, at: u64) -> Result<Vec<u8>, BagError> {
        let size = field_u32(fields, "size").map_err(|m| self.corrupt(at, m))? as usize;
        let compression = fields
            .get("compression")
            .map(|v| String::from_utf8_lossy(v).into_owned())
            .ok_or_else(|| self.corrupt(at, "chunk without a compression field".into()))?;
        let fail = |m: String| self.corrupt(at, format!("{compression} chunk: {m}"));
        let out = match compression.as_str() {
            "none" => data,
            "bz2" => {
                let mut out = Vec::with_capacity(size);
                bzip2::read::BzDecoder::new(&data[..])
                    .read_to_end(&mut out)
                    .map_err(|e| fail(e.to_string()))?;
                out
            }
            "lz4" => {
                let mut out = Vec::with_capacity(size);
                lz4_flex::frame::FrameDecoder::new(&data[..])
                    .read_to_end(&mut out)
                    .map_err(|e| fail(e.to_string()))?;
                out
            }
            other => {
                return Err(fail(format!(
                    "unsupported compression '{other}' (none, bz2, lz4)"
                )))
            }
        };
        if out.len() != size {
            return Err(fail(format!(
                "decompressed to {} bytes, the header says {size}",
                out.len()
            )));
        }
        Ok(out)
    }

    /// One record at `at`, or None when the file ends inside it.
    fn read_record(&self, f: &mut impl Read, at: u64) -> Result<Option<Record>, BagError> {
        let io = |source| BagError::Io {
            path: self.path.clone(),
            source,
        };
        let left = self.len.saturating_sub(at);
        let mut n = [0u8; 4];
        if left < 4 || read_up_to(f, &mut n).map_err(io)? < 4 {
            return Ok(None);
        }
        let header_len = le_u32(&n) as u64;
        if header_len + 8 > left {
            return Ok(None);
        }
        let mut header = vec![0u8; header_len as usize];
        f.read_exact(&mut header).map_err(io)?;
        f.read_exact(&mut n).map_err(io)?;
        let data_len = le_u32(&n) as u64;
        if data_len >= MAX_RECORD {
            return Err(self.corrupt(at, format!("record data length {data_len}")));
        }
        if header_len + 8 + data_len > left {
            return Ok(None);
        }
        let mut data = vec![0u8; data_len as usize];
        f.read_exact(&mut data).map_err(io)?;
        Ok(Some(Record {
            header,
            data,
            size: 8 + header_len + data_len,
        }))
    }

    fn corrupt(&self, offset: u64, message: String) -> BagError {
        BagError::Corrupt {
            path: self.path.clone(),
            offset,
            message,
        }
    }

    fn truncated(&self, what: String) -> BagError {
        BagError::Truncated {
            path: self.path.clone(),
            len: self.len,
            what,
        }
    }
}

struct Record {
    header: Vec<u8>,
    data: Vec<u8>,
    /// Bytes the whole record takes in the file.
    size: u64,
}

type Fields<'a> = BTreeMap<&'a str, &'a [u8]>;

/// `name=value` fields of a record header, each prefixed by its u32 length.
fn parse_fields(mut h: &[u8]) -> Result<Fields<'_>, String> {
    let mut out = BTreeMap::new();
    while !h.is_empty() {
        if h.len() < 4 {
            return Err("header field length cut short".into());
        }
        let n = le_u32(&h[..4]) as usize;
        let rest = &h[4..];
        if n > rest.len() {
            return Err(format!("header field of {n} bytes overruns its header"));
        }
        let field = &rest[..n];
        let eq = field
            .iter()
            .position(|&b| b == b'=')
            .ok_or("header field without '='")?;
        let name = std::str::from_utf8(&field[..eq]).map_err(|_| "header field name not UTF-8")?;
        out.insert(name, &field[eq + 1..]);
        h = &rest[n..];
    }
    Ok(out)
}

/// (header, data start, data length) of the record at `pos` of an in-memory chunk.
fn split_record(d: &[u8], pos: usize) -> Result<(&[u8], usize, usize), String> {
    let need = |n: usize, what: &str| {
        if n > d.len() {
            Err(format!("{what} overruns the chunk"))
        } else {
            Ok(())
        }
    };
    need(pos + 4, "record length")?;
    let hl = le_u32(&d[pos..pos + 4]) as usize;
    need(pos + 8 + hl, "record header")?;
    let header = &d[pos + 4..pos + 4 + hl];
    let dl = le_u32(&d[pos + 4 + hl..pos + 8 + hl]) as usize;
    need(pos + 8 + hl + dl, "record data")?;
    Ok((header, pos + 8 + hl, dl))
}

fn op(fields: &Fields<'_>) -> Option<u8> {
    fields.get("op").filter(|v| v.len() == 1).map(|v| v[0])
}

fn field_u32(fields: &Fields<'_>, name: &str) -> Result<u32, String> {
    match fields.get(name) {
        Some(v) if v.len() == 4 => Ok(le_u32(v)),
        Some(v) => Err(format!("field '{name}' has {} bytes, not 4", v.len())),
        None => Err(format!("missing header field '{name}'")),
    }
}

fn field_u64(fields: &Fields<'_>, name: &str) -> Result<u64, String> {
    match fields.get(name) {
        Some(v) if v.len() == 8 => Ok(u64::from_le_bytes(v[..8].try_into().expect("8 bytes"))),
        Some(v) => Err(format!("field '{name}' has {} bytes, not 8", v.len())),
        None => Err(format!("missing header field '{name}'")),
    }
}

fn le_u32(b: &[u8]) -> u32 {
    u32::from_le_bytes(b[..4].try_into().expect("4 bytes"))
}

/// `read` until `buf` is full or the stream ends; how many bytes arrived.
fn read_up_to(f: &mut impl Read, buf: &mut [u8]) -> std::io::Result<usize> {
    let mut got = 0;
    while got < buf.len() {
        match f.read(&mut buf[got..])? {
            0 => break,
            n => got += n,
        }
    }
    Ok(got)
}

#[cfg(test)]
mod tests {
    use super::*;

    fn field(name: &str, value: &[u8]) -> Vec<u8> {
        let mut f = ((name.len() + 1 + value.len()) as u32)
            .to_le_bytes()
            .to_vec();
        f.extend_from_slice(name.as_bytes());
        f.push(b'=');
        f.extend_from_slice(value);
        f
    }

    #[test]
    fn header_fields_parse_and_bad_ones_are_named() {
        let mut h = field("op", &[5]);
        h.extend(field("compression", b"none"));
        let f = parse_fields(&h).unwrap();
        assert_eq!(op(&f), Some(5));
        assert_eq!(f["compression"], b"none");
        assert!(field_u32(&f, "size").unwrap_err().contains("size"));
        let mut cut = h.clone();
        cut.truncate(h.len() - 2);
        assert!(parse_fields(&cut).unwrap_err().contains("overruns"));
    }

    /// A bag of just a bag header announcing `chunks` chunks, its index at the end.
    fn header_only_bag(chunks: u32) -> Vec<u8> {
        let mut h = field("op", &[OP_BAG_HEADER]);
        h.extend(field("conn_count", &0u32.to_le_bytes()));
        h.extend(field("chunk_count", &chunks.to_le_bytes()));
        // magic, header length, header (with the 22-byte index_pos field), data length 0
        let len = (MAGIC.len() + 4 + h.len() + 22 + 4) as u64;
        h.extend(field("index_pos", &len.to_le_bytes()));
        let mut b = MAGIC.to_vec();
        b.extend((h.len() as u32).to_le_bytes());
        b.extend(h);
        b.extend(0u32.to_le_bytes());
        assert_eq!(b.len() as u64, len);
        b
    }

    #[test]
    fn a_missing_chunk_or_a_foreign_file_is_named() {
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("x.bag");
        std::fs::write(&path, header_only_bag(0)).unwrap();
        let mut bag = Bag::open(&path, BagOpen::default()).unwrap();
        let info = bag.walk(|_, _| Ok::<(), BagError>(()), |_| {}).unwrap();
        assert_eq!((info.chunks, info.truncated), (0, None));
        std::fs::write(&path, header_only_bag(2)).unwrap();
        let mut bag = Bag::open(&path, BagOpen::default()).unwrap();
        let e = bag
            .walk(|_, _| Ok::<(), BagError>(()), |_| {})
            .unwrap_err()
            .to_string();
        assert!(
            e.contains("x.bag") && e.contains("announces 2 chunks"),
            "{e}"
        );
        std::fs::write(&path, b"#ROSBAG V1.2\n").unwrap();
        let e = Bag::open(&path, BagOpen::default())
            .err()
            .unwrap()
            .to_string();
        assert!(
            e.contains("not a ROS 1 bag (v2.0)") && e.contains("V1.2"),
            "{e}"
        );
    }

    #[test]
    fn records_overrunning_a_chunk_are_errors() {
        let mut d = 4u32.to_le_bytes().to_vec();
        d.extend([1, 2, 3, 4]);
        d.extend(10u32.to_le_bytes());
        d.extend([0; 3]);
        assert!(split_record(&d, 0).unwrap_err().contains("record data"));
    }
}
