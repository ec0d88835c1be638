//! A reader for the Python pickles that hold GNM trajectory poses (`traj_data.pkl`).
//!
//! Generic pickle crates stop at numpy arrays: numpy pickles an array as a call to
//! `numpy.core.multiarray._reconstruct` (numpy 2: `numpy._core.multiarray`) followed by a
//! `__setstate__` tuple `(version, shape, dtype, is_fortran, raw bytes)`, or, at protocol 5, as
//! `numpy.core.numeric._frombuffer(bytearray, dtype, shape, order)`; at protocol 2 the raw bytes
//! even travel as `_codecs.encode(latin-1 text, "latin1")`. This module runs the pickle opcodes
//! (protocols 2–5) into a small object graph and then interprets exactly those numpy calls —
//! nothing is ever executed, and any other callable stays an inert [`Value::Object`].

use std::collections::HashMap;
use std::fmt;

/// A decoded pickle value with numpy arrays already interpreted.
#[derive(Debug, Clone, PartialEq)]
pub enum Value {
    None,
    Bool(bool),
    Int(i64),
    Float(f64),
    Str(String),
    Bytes(Vec<u8>),
    Tuple(Vec<Value>),
    List(Vec<Value>),
    /// Insertion order kept; keys may be any value.
    Dict(Vec<(Value, Value)>),
    Array(NdArray),
    Dtype(Dtype),
    Global {
        module: String,
        name: String,
    },
    /// A call to a callable this reader does not interpret (kept, never run).
    Object {
        callable: String,
        args: Box<Value>,
        state: Option<Box<Value>>,
    },
}

impl Value {
    /// A short type name for error messages.
    pub fn type_name(&self) -> String {
        match self {
            Value::None => "None".into(),
            Value::Bool(_) => "bool".into(),
            Value::Int(_) => "int".into(),
            Value::Float(_) => "float".into(),
            Value::Str(_) => "str".into(),
            Value::Bytes(_) => "bytes".into(),
            Value::Tuple(_) => "tuple".into(),
            Value::List(_) => "list".into(),
            Value::Dict(_) => "dict".into(),
            Value::Array(a) => format!("ndarray {} {:?}", a.dtype, a.shape),
            Value::Dtype(_) => "dtype".into(),
            Value::Global { module, name } => format!("{module}.{name}"),
            Value::Object { callable, .. } => format!("{callable}(...)"),
        }
    }

    /// Look up a string key in a dict (Python 2 byte-string keys match too).
    pub fn get(&self, key: &str) -> Option<&Value> {
        let Value::Dict(items) = self else {
            return None;
        };
        items.iter().find_map(|(k, v)| match k {
            Value::Str(s) if s == key => Some(v),
            Value::Bytes(b) if b == key.as_bytes() => Some(v),
            _ => None,
        })
    }

    /// The string keys of a dict, for "keys present" messages.
    pub fn keys(&self) -> Vec<String> {
        match self {
            Value::Dict(items) => items
                .iter()
                .map(|(k, _)| match k {
                    Value::Str(s) => s.clone(),
                    Value::Bytes(b) => String::from_utf8_lossy(b).into_owned(),
                    other => other.type_name(),
                })
                .collect(),
            _ => Vec::new(),
        }
    }

    /// View a number, an ndarray or a (nested) list/tuple of numbers as an array of f64.
    pub fn to_array(&self) -> Option<NdArray> {
        match self {
            Value::Array(a) => Some(a.clone()),
            Value::Float(x) => Some(NdArray::scalar(*x)),
            Value::Int(i) => Some(NdArray::scalar(*i as f64)),
            Value::Bool(b) => Some(NdArray::scalar(*b as u8 as f64)),
            Value::List(items) | Value::Tuple(items) => {
                let parts: Vec<NdArray> =
                    items.iter().map(Value::to_array).collect::<Option<_>>()?;
                let inner = parts.first().map(|p| p.shape.clone()).unwrap_or_default();
                if parts.iter().any(|p| p.shape != inner) {
                    return None; // ragged
                }
                let mut shape = vec![parts.len()];
                shape.extend(inner);
                let data = parts.into_iter().flat_map(|p| p.data).collect();
                Some(NdArray {
                    shape,
                    data,
                    dtype: "list".into(),
                })
            }
            _ => None,
        }
    }
}

/// A numpy array converted to f64, in C (row-major) order whatever its pickled layout.
#[derive(Debug, Clone, PartialEq)]
pub struct NdArray {
    pub shape: Vec<usize>,
    pub data: Vec<f64>,
    /// The pickled element type, e.g. `<f8`, `>f4`, `<i8` (for messages).
    pub dtype: String,
}

impl NdArray {
    fn scalar(x: f64) -> Self {
        NdArray {
            shape: Vec::new(),
            data: vec![x],
            dtype: "scalar".into(),
        }
    }
}

/// A numpy dtype as pickled: `numpy.dtype("f8", False, True)` plus its state's byte order.
#[derive(Debug, Clone, PartialEq)]
pub struct Dtype {
    /// `f`, `i`, `u` or `b`.
    pub kind: char,
    pub size: usize,
    pub big_endian: bool,
}

impl fmt::Display for Dtype {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        let order = if self.size == 1 {
            '|'
        } else if self.big_endian {
            '>'
        } else {
            '<'
        };
        write!(f, "{order}{}{}", self.kind, self.size)
    }
}

/// What went wrong, and where in the byte stream.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
#[error("at byte {offset}: {message}")]
pub struct PickleError {
    pub offset: usize,
    pub message: String,
}

/// Decode a whole pickle.
pub fn loads(bytes: &[u8]) -> Result<Value, PickleError> {
    let mut vm = Machine {
        input: bytes,
        pos: 0,
        nodes: Vec::new(),
        stack: Vec::new(),
        memo: HashMap::new(),
    };
    let root = vm.run()?;
    let mut resolving = vec![false; vm.nodes.len()];
    vm.resolve(root, &mut resolving, 0)
        .map_err(|message| PickleError {
            offset: bytes.len(),
            message,
        })
}

type Id = usize;

/// The object graph the opcodes build; children are arena ids so that memoized objects mutated
/// later (dicts filled by SETITEMS, objects given state by BUILD) are seen by every reference.
#[derive(Debug)]
enum Node {
    None,
    Bool(bool),
    Int(i64),
    Float(f64),
    Str(String),
    Bytes(Vec<u8>),
    Tuple(Vec<Id>),
    List(Vec<Id>),
    Dict(Vec<(Id, Id)>),
    Global(String, String),
    Call {
        func: Id,
        args: Id,
        state: Option<Id>,
    },
}

#[derive(Debug, Clone, Copy)]
enum Item {
    Mark,
    Obj(Id),
}

struct Machine<'a> {
    input: &'a [u8],
    pos: usize,
    nodes: Vec<Node>,
    stack: Vec<Item>,
    memo: HashMap<u64, Id>,
}

/// Nesting deeper than this is not a trajectory file (and would risk the native stack).
const MAX_DEPTH: usize = 256;

impl<'a> Machine<'a> {
    fn err<T>(&self, at: usize, message: impl Into<String>) -> Result<T, PickleError> {
        Err(PickleError {
            offset: at,
            message: message.into(),
        })
    }

    fn take(&mut self, n: u64, what: &str) -> Result<&'a [u8], PickleError> {
        let left = (self.input.len() - self.pos) as u64;
        if n > left {
            return self.err(
                self.pos,
                format!("truncated: {what} needs {n} bytes, {left} left"),
            );
        }
        let s = &self.input[self.pos..self.pos + n as usize];
        self.pos += n as usize;
        Ok(s)
    }

    fn uint(&mut self, n: usize, what: &str) -> Result<u64, PickleError> {
        let b = self.take(n as u64, what)?;
        Ok(b.iter().rev().fold(0u64, |acc, &x| (acc << 8) | x as u64))
    }

    fn line(&mut self, what: &str) -> Result<String, PickleError> {
        let start = self.pos;
        let rest = &self.input[self.pos..];
        let Some(n) = rest.iter().position(|&b| b == b'\n') else {
            return self.err(start, format!("truncated: {what} has no end of line"));
        };
        self.pos += n + 1;
        String::from_utf8(rest[..n].to_vec())
            .or_else(|_| self.err(start, format!("{what} is not UTF-8")))
    }

    fn push(&mut self, node: Node) -> Id {
        self.nodes.push(node);
        let id = self.nodes.len() - 1;
        self.stack.push(Item::Obj(id));
        id
    }

    fn pop(&mut self, at: usize, op: &str) -> Result<Id, PickleError> {
        match self.stack.pop() {
            Some(Item::Obj(id)) => Ok(id),
            Some(Item::Mark) => self.err(
                at,
                format!("{op}: found a MARK where an object was expected"),
            ),
            None => self.err(at, format!("{op}: stack is empty")),
        }
    }

    fn top(&self, at: usize, op: &str) -> Result<Id, PickleError> {
        match self.stack.last() {
            Some(Item::Obj(id)) => Ok(*id),
            _ => self.err(at, format!("{op}: no object on the stack")),
        }
    }

    /// Pop everything above the topmost MARK (and the mark).
    fn pop_mark(&mut self, at: usize, op: &str) -> Result<Vec<Id>, PickleError> {
        let Some(m) = self.stack.iter().rposition(|i| matches!(i, Item::Mark)) else {
            return self.err(at, format!("{op}: no MARK on the stack"));
        };
        let items = self
            .stack
            .drain(m..)
            .skip(1)
            .map(|i| match i {
                Item::Obj(id) => id,
                Item::Mark => unreachable!("rposition found the topmost mark"),
            })
            .collect();
        Ok(items)
    }

    fn string(&mut self, n: u64, op: &str) -> Result<(), PickleError> {
        let at = self.pos;
        let b = self.take(n, op)?;
        let s = String::from_utf8(b.to_vec())
            .or_else(|_| self.err(at, format!("{op}: text is not valid UTF-8")))?;
        self.push(Node::Str(s));
        Ok(())
    }

    fn bytes(&mut self, n: u64, op: &str) -> Result<(), PickleError> {
        let b = self.take(n, op)?.to_vec();
        self.push(Node::Bytes(b));
        Ok(())
    }

    fn memo_put(&mut self, key: u64, at: usize, op: &str) -> Result<(), PickleError> {
        let id = self.top(at, op)?;
        self.memo.insert(key, id);
        Ok(())
    }

    fn memo_get(&mut self, key: u64, at: usize, op: &str) -> Result<(), PickleError> {
        match self.memo.get(&key) {
            Some(&id) => {
                self.stack.push(Item::Obj(id));
                Ok(())
            }
            None => self.err(at, format!("{op}: memo key {key} was never stored")),
        }
    }

    fn set_items(&mut self, dict: Id, kv: &[Id], at: usize, op: &str) -> Result<(), PickleError> {
        if !kv.len().is_multiple_of(2) {
            return self.err(at, format!("{op}: odd number of items ({})", kv.len()));
        }
        match &mut self.nodes[dict] {
            Node::Dict(items) => {
                items.extend(kv.chunks(2).map(|c| (c[0], c[1])));
                Ok(())
            }
            _ => self.err(at, format!("{op}: target is not a dict")),
        }
    }

    fn append(&mut self, list: Id, vals: &[Id], at: usize, op: &str) -> Result<(), PickleError> {
        match &mut self.nodes[list] {
            Node::List(items) => {
                items.extend_from_slice(vals);
                Ok(())
            }
            _ => self.err(at, format!("{op}: target is not a list")),
        }
    }

    fn run(&mut self) -> Result<Id, PickleError> {
        loop {
            let at = self.pos;
            let Some(&op) = self.input.get(self.pos) else {
                return self.err(at, "truncated: the pickle ends before its STOP opcode");
            };
            self.pos += 1;
            match op {
                0x80 => {
                    let v = self.uint(1, "PROTO")?;
                    if v > 5 {
                        return self.err(at, format!("unsupported pickle protocol {v}"));
                    }
                }
                0x95 => {
                    self.uint(8, "FRAME")?; // framing only groups opcodes; nothing to do
                }
                b'.' => {
                    let id = self.pop(at, "STOP")?;
                    return Ok(id);
                }
                b'(' => self.stack.push(Item::Mark),
                b'N' => {
                    self.push(Node::None);
                }
                0x88 => {
                    self.push(Node::Bool(true));
                }
                0x89 => {
                    self.push(Node::Bool(false));
                }
                b'J' => {
                    let v = self.uint(4, "BININT")? as u32 as i32;
                    self.push(Node::Int(v as i64));
                }
                b'K' => {
                    let v = self.uint(1, "BININT1")?;
                    self.push(Node::Int(v as i64));
                }
                b'M' => {
                    let v = self.uint(2, "BININT2")?;
                    self.push(Node::Int(v as i64));
                }
                0x8a | 0x8b => {
                    let n = if op == 0x8a {
                        self.uint(1, "LONG1")?
                    } else {
                        self.uint(4, "LONG4")?
                    };
                    let b = self.take(n, "LONG")?;
                    if n > 8 {
                        return self
                            .err(at, format!("integer of {n} bytes does not fit in 64 bits"));
                    }
                    let mut v: i64 = 0;
                    for (i, &x) in b.iter().enumerate() {
                        v |= (x as i64) << (8 * i);
                    }
                    if n > 0 && n < 8 && b[n as usize - 1] & 0x80 != 0 {
                        v -= 1i64 << (8 * n); // two's complement sign
                    }
                    self.push(Node::Int(v));
                }
                b'G' => {
                    let b = self.take(8, "BINFLOAT")?;
                    let v = f64::from_be_bytes(b.try_into().expect("8 bytes"));
                    self.push(Node::Float(v));
                }
                0x8c => {
                    let n = self.uint(1, "SHORT_BINUNICODE")?;
                    self.string(n, "SHORT_BINUNICODE")?;
                }
                b'X' => {
                    let n = self.uint(4, "BINUNICODE")?;
                    self.string(n, "BINUNICODE")?;
                }
                0x8d => {
                    let n = self.uint(8, "BINUNICODE8")?;
                    self.string(n, "BINUNICODE8")?;
                }
                b'C' => {
                    let n = self.uint(1, "SHORT_BINBYTES")?;
                    self.bytes(n, "SHORT_BINBYTES")?;
                }
                b'B' => {
                    let n = self.uint(4, "BINBYTES")?;
                    self.bytes(n, "BINBYTES")?;
                }
                0x8e => {
                    let n = self.uint(8, "BINBYTES8")?;
                    self.bytes(n, "BINBYTES8")?;
                }
                0x96 => {
                    let n = self.uint(8, "BYTEARRAY8")?;
                    self.bytes(n, "BYTEARRAY8")?;
                }
                // Python 2 `str`: raw bytes (numpy's array data in Python 2 pickles).
                b'U' => {
                    let n = self.uint(1, "SHORT_BINSTRING")?;
                    self.bytes(n, "SHORT_BINSTRING")?;
                }
                b'T' => {
                    let n = self.uint(4, "BINSTRING")?;
                    self.bytes(n, "BINSTRING")?;
                }
                b']' | 0x8f => {
                    self.push(Node::List(Vec::new())); // a set is read as a list
                }
                b'}' => {
                    self.push(Node::Dict(Vec::new()));
                }
                b')' => {
                    self.push(Node::Tuple(Vec::new()));
                }
                0x85..=0x87 => {
                    let n = (op - 0x84) as usize;
                    if self.stack.len() < n {
                        return self.err(at, format!("TUPLE{n}: stack has fewer than {n} items"));
                    }
                    let mut items = Vec::with_capacity(n);
                    for _ in 0..n {
                        items.push(self.pop(at, "TUPLEn")?);
                    }
                    items.reverse();
                    self.push(Node::Tuple(items));
                }
                b't' => {
                    let items = self.pop_mark(at, "TUPLE")?;
                    self.push(Node::Tuple(items));
                }
                b'l' => {
                    let items = self.pop_mark(at, "LIST")?;
                    self.push(Node::List(items));
                }
                0x91 => {
                    let items = self.pop_mark(at, "FROZENSET")?;
                    self.push(Node::List(items));
                }
                b'd' => {
                    let items = self.pop_mark(at, "DICT")?;
                    let d = self.push(Node::Dict(Vec::new()));
                    self.set_items(d, &items, at, "DICT")?;
                }
                b'a' => {
                    let v = self.pop(at, "APPEND")?;
                    let l = self.top(at, "APPEND")?;
                    self.append(l, &[v], at, "APPEND")?;
                }
                b'e' | 0x90 => {
                    let items = self.pop_mark(at, "APPENDS")?;
                    let l = self.top(at, "APPENDS")?;
                    self.append(l, &items, at, "APPENDS")?;
                }
                b's' => {
                    let v = self.pop(at, "SETITEM")?;
                    let k = self.pop(at, "SETITEM")?;
                    let d = self.top(at, "SETITEM")?;
                    self.set_items(d, &[k, v], at, "SETITEM")?;
                }
                b'u' => {
                    let items = self.pop_mark(at, "SETITEMS")?;
                    let d = self.top(at, "SETITEMS")?;
                    self.set_items(d, &items, at, "SETITEMS")?;
                }
                b'c' => {
                    let module = self.line("GLOBAL module")?;
                    let name = self.line("GLOBAL name")?;
                    self.push(Node::Global(module, name));
                }
                0x93 => {
                    let name = self.pop(at, "STACK_GLOBAL")?;
                    let module = self.pop(at, "STACK_GLOBAL")?;
                    match (&self.nodes[module], &self.nodes[name]) {
                        (Node::Str(m), Node::Str(n)) => {
                            let g = Node::Global(m.clone(), n.clone());
                            self.push(g);
                        }
                        _ => return self.err(at, "STACK_GLOBAL: module and name must be strings"),
                    }
                }
                b'R' | 0x81 => {
                    let args = self.pop(at, "REDUCE")?;
                    let func = self.pop(at, "REDUCE")?;
                    self.push(Node::Call {
                        func,
                        args,
                        state: None,
                    });
                }
                0x92 => {
                    let _kwargs = self.pop(at, "NEWOBJ_EX")?;
                    let args = self.pop(at, "NEWOBJ_EX")?;
                    let func = self.pop(at, "NEWOBJ_EX")?;
                    self.push(Node::Call {
                        func,
                        args,
                        state: None,
                    });
                }
                b'b' => {
                    let st = self.pop(at, "BUILD")?;
                    let obj = self.top(at, "BUILD")?;
                    match &mut self.nodes[obj] {
                        Node::Call { state, .. } => *state = Some(st),
                        _ => return self.err(at, "BUILD: target is not a constructed object"),
                    }
                }
                0x94 => {
                    let key = self.memo.len() as u64;
                    self.memo_put(key, at, "MEMOIZE")?;
                }
                b'q' => {
                    let key = self.uint(1, "BINPUT")?;
                    self.memo_put(key, at, "BINPUT")?;
                }
                b'r' => {
                    let key = self.uint(4, "LONG_BINPUT")?;
                    self.memo_put(key, at, "LONG_BINPUT")?;
                }
                b'p' => {
                    let l = self.line("PUT")?;
                    let key = l
                        .trim()
                        .parse()
                        .or_else(|_| self.err(at, "PUT: bad memo key"))?;
                    self.memo_put(key, at, "PUT")?;
                }
                b'h' => {
                    let key = self.uint(1, "BINGET")?;
                    self.memo_get(key, at, "BINGET")?;
                }
                b'j' => {
                    let key = self.uint(4, "LONG_BINGET")?;
                    self.memo_get(key, at, "LONG_BINGET")?;
                }
                b'g' => {
                    let l = self.line("GET")?;
                    let key = l
                        .trim()
                        .parse()
                        .or_else(|_| self.err(at, "GET: bad memo key"))?;
                    self.memo_get(key, at, "GET")?;
                }
                b'0' => {
                    self.stack.pop();
                }
                b'1' => {
                    let id = self.top(at, "DUP")?;
                    self.stack.push(Item::Obj(id));
                }
                b'2' => {
                    self.pop_mark(at, "POP_MARK")?;
                }
                0x97 | 0x98 => {
                    return self.err(
                        at,
                        "out-of-band buffers (pickle protocol 5 buffer_callback) are not supported",
                    )
                }
                other => {
                    return self.err(
                        at,
                        format!(
                            "unsupported or invalid opcode 0x{other:02x} ({:?})",
                            other as char
                        ),
                    )
                }
            }
        }
    }

    fn resolve(&self, id: Id, busy: &mut [bool], depth: usize) -> Result<Value, String> {
        if depth > MAX_DEPTH {
            return Err(format!("objects nested deeper than {MAX_DEPTH}"));
        }
        if busy[id] {
            return Err("self-referencing object".into());
        }
        busy[id] = true;
        let mut all = |ids: &[Id]| -> Result<Vec<Value>, String> {
            ids.iter()
                .map(|&i| self.resolve(i, busy, depth + 1))
                .collect()
        };
        let v = match &self.nodes[id] {
            Node::None => Value::None,
            Node::Bool(b) => Value::Bool(*b),
            Node::Int(i) => Value::Int(*i),
            Node::Float(x) => Value::Float(*x),
            Node::Str(s) => Value::Str(s.clone()),
            Node::Bytes(b) => Value::Bytes(b.clone()),
            Node::Tuple(ids) => Value::Tuple(all(ids)?),
            Node::List(ids) => Value::List(all(ids)?),
            Node::Dict(kv) => {
                let mut out = Vec::with_capacity(kv.len());
                for &(k, v) in kv {
                    let k = self.resolve(k, busy, depth + 1)?;
                    let v = self.resolve(v, busy, depth + 1)?;
                    out.push((k, v));
                }
                Value::Dict(out)
            }
            Node::Global(m, n) => Value::Global {
                module: m.clone(),
                name: n.clone(),
            },
            Node::Call { func, args, state } => {
                let func = self.resolve(*func, busy, depth + 1)?;
                let args = self.resolve(*args, busy, depth + 1)?;
                let state = match state {
                    Some(s) => Some(self.resolve(*s, busy, depth + 1)?),
                    None => None,
                };
                interpret_call(func, args, state)?
            }
        };
        busy[id] = false;
        Ok(v)
    }
}

fn is_numpy(module: &str, sub: &str) -> bool {
    // numpy 1.x: numpy.core.<sub>; numpy 2.x: numpy._core.<sub>
    module
        .strip_prefix("numpy.core.")
        .or_else(|| module.strip_prefix("numpy._core."))
        == Some(sub)
}

/// Give meaning to the few callables numpy and Python use to pickle arrays and bytes.
fn interpret_call(func: Value, args: Value, state: Option<Value>) -> Result<Value, String> {
    let Value::Global { module, name } = &func else {
        return Err(format!("call of a non-global {}", func.type_name()));
    };
    let args_vec = match &args {
        Value::Tuple(a) => a.as_slice(),
        _ => &[],
    };
    match (module.as_str(), name.as_str()) {
        ("_codecs", "encode") => match args_vec {
            [Value::Str(s), Value::Str(enc)] if is_latin1(enc) => latin1(s).map(Value::Bytes),
            _ => Err(format!("_codecs.encode with unexpected arguments {args:?}")),
        },
        ("builtins" | "__builtin__", "bytearray" | "bytes") => match args_vec {
            [] => Ok(Value::Bytes(Vec::new())),
            [Value::Bytes(b)] => Ok(Value::Bytes(b.clone())),
            [Value::Str(s), Value::Str(enc)] if is_latin1(enc) => latin1(s).map(Value::Bytes),
            _ => Err(format!("{name} with unexpected arguments {args:?}")),
        },
        ("numpy", "dtype") => dtype_from(args_vec, state.as_ref()).map(Value::Dtype),
        (m, "_reconstruct") if is_numpy(m, "multiarray") => {
            let Some(state) = state else {
                return Err("numpy _reconstruct without __setstate__ state".into());
            };
            array_from_state(&state).map(Value::Array)
        }
        (m, "_frombuffer") if is_numpy(m, "numeric") => match args_vec {
            [Value::Bytes(buf), Value::Dtype(dt), shape, Value::Str(order)] => {
                let shape = shape_from(shape)?;
                decode_array(buf, dt, &shape, order == "F").map(Value::Array)
            }
            _ => Err(format!(
                "numpy _frombuffer with unexpected arguments {args:?}"
            )),
        },
        (m, "scalar") if is_numpy(m, "multiarray") => match args_vec {
            [Value::Dtype(dt), Value::Bytes(buf)] => {
                let a = decode_array(buf, dt, &[], false)?;
                Ok(Value::Float(a.data[0]))
            }
            _ => Err(format!("numpy scalar with unexpected arguments {args:?}")),
        },
        _ => Ok(Value::Object {
            callable: format!("{module}.{name}"),
            args: Box::new(args),
            state: state.map(Box::new),
        }),
    }
}

fn is_latin1(enc: &str) -> bool {
    matches!(enc, "latin1" | "latin-1" | "iso-8859-1" | "ISO-8859-1")
}

fn latin1(s: &str) -> Result<Vec<u8>, String> {
    s.chars()
        .map(|c| u8::try_from(c as u32).map_err(|_| format!("character {c:?} is not latin-1")))
        .collect()
}

/// `numpy.dtype(("f8", False, True))` then `__setstate__((3, "<", ...))`.
fn dtype_from(args: &[Value], state: Option<&Value>) -> Result<Dtype, String> {
    let code = match args.first() {
        Some(Value::Str(s)) => s.clone(),
        Some(Value::Bytes(b)) => String::from_utf8_lossy(b).into_owned(),
        _ => return Err(format!("numpy.dtype with unexpected arguments {args:?}")),
    };
    let mut chars = code.chars();
    let kind = chars.next().unwrap_or('?');
    let size: usize = chars
        .as_str()
        .parse()
        .map_err(|_| format!("unsupported numpy dtype {code:?}"))?;
    let ok = match kind {
        'f' => matches!(size, 2 | 4 | 8),
        'i' | 'u' => matches!(size, 1 | 2 | 4 | 8),
        'b' => size == 1,
        _ => false,
    };
    if !ok {
        return Err(format!(
            "unsupported numpy dtype {code:?} (need float, int, uint or bool)"
        ));
    }
    let order = match state {
        Some(Value::Tuple(s)) => match s.get(1) {
            Some(Value::Str(o)) => o.clone(),
            _ => "|".into(),
        },
        _ => "=".into(),
    };
    let big_endian = match order.as_str() {
        ">" => true,
        "<" | "|" => false,
        "=" => cfg!(target_endian = "big"),
        other => return Err(format!("unknown numpy byte order {other:?}")),
    };
    Ok(Dtype {
        kind,
        size,
        big_endian,
    })
}

fn shape_from(v: &Value) -> Result<Vec<usize>, String> {
    match v {
        Value::Tuple(items) | Value::List(items) => items
            .iter()
            .map(|d| match d {
                Value::Int(n) if *n >= 0 => Ok(*n as usize),
                other => Err(format!("bad array dimension {other:?}")),
            })
            .collect(),
        Value::Int(n) if *n >= 0 => Ok(vec![*n as usize]),
        other => Err(format!("bad array shape {other:?}")),
    }
}

/// ndarray `__setstate__`: `(version, shape, dtype, is_fortran, data)`; version may be absent.
fn array_from_state(state: &Value) -> Result<NdArray, String> {
    let Value::Tuple(items) = state else {
        return Err(format!(
            "ndarray state is a {}, not a tuple",
            state.type_name()
        ));
    };
    let items = match items.as_slice() {
        [Value::Int(_), rest @ ..] if rest.len() == 4 => rest,
        rest if rest.len() == 4 => rest,
        _ => {
            return Err(format!(
                "ndarray state has {} items, expected 4 or 5",
                items.len()
            ))
        }
    };
    let shape = shape_from(&items[0])?;
    let Value::Dtype(dt) = &items[1] else {
        return Err(format!("ndarray dtype is a {}", items[1].type_name()));
    };
    let fortran = matches!(items[2], Value::Bool(true) | Value::Int(1));
    match &items[3] {
        Value::Bytes(buf) => decode_array(buf, dt, &shape, fortran),
        other => Err(format!(
            "ndarray data is a {} (object arrays are not supported)",
            other.type_name()
        )),
    }
}

fn decode_array(buf: &[u8], dt: &Dtype, shape: &[usize], fortran: bool) -> Result<NdArray, String> {
    let count = shape
        .iter()
        .try_fold(1usize, |acc, &d| acc.checked_mul(d))
        .ok_or_else(|| format!("array shape {shape:?} overflows"))?;
    if Some(buf.len()) != count.checked_mul(dt.size) {
        return Err(format!(
            "array data has {} bytes but shape {shape:?} of {dt} needs {}",
            buf.len(),
            count.saturating_mul(dt.size)
        ));
    }
    let flat: Vec<f64> = buf.chunks_exact(dt.size).map(|c| element(c, dt)).collect();
    let data = if fortran && shape.len() > 1 {
        fortran_to_c(&flat, shape)
    } else {
        flat
    };
    Ok(NdArray {
        shape: shape.to_vec(),
        data,
        dtype: dt.to_string(),
    })
}

fn element(c: &[u8], dt: &Dtype) -> f64 {
    let mut b = [0u8; 8];
    b[..c.len()].copy_from_slice(c);
    if dt.big_endian {
        b[..c.len()].reverse();
    }
    match (dt.kind, dt.size) {
        ('f', 8) => f64::from_le_bytes(b),
        ('f', 4) => f32::from_le_bytes(b[..4].try_into().expect("4 bytes")) as f64,
        ('f', 2) => half::f16::from_le_bytes([b[0], b[1]]).to_f64(),
        ('u', _) | ('b', _) => u64::from_le_bytes(b) as f64,
        ('i', n) => {
            let shift = 64 - 8 * n as u32;
            ((i64::from_le_bytes(b) << shift) >> shift) as f64 // sign-extend
        }
        _ => f64::NAN, // dtype_from admits no other kinds
    }
}

/// Reorder column-major data to row-major.
fn fortran_to_c(flat: &[f64], shape: &[usize]) -> Vec<f64> {
    let n = flat.len();
    let mut out = Vec::with_capacity(n);
    let mut idx = vec![0usize; shape.len()];
    for _ in 0..n {
        // Column-major offset: the first index varies fastest.
        let off = shape
            .iter()
            .zip(&idx)
            .rev()
            .fold(0, |off, (&dim, &i)| off * dim + i);
        out.push(flat[off]);
        // Advance the row-major multi-index: the last index varies fastest.
        for (i, &dim) in idx.iter_mut().zip(shape).rev() {
            *i += 1;
            if *i < dim {
                break;
            }
            *i = 0;
        }
    }
    out
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn fortran_reorder() {
        // A 2×3 matrix [[1,2,3],[4,5,6]] is stored column-major as 1,4,2,5,3,6.
        let c = fortran_to_c(&[1., 4., 2., 5., 3., 6.], &[2, 3]);
        assert_eq!(c, vec![1., 2., 3., 4., 5., 6.]);
    }

    #[test]
    fn hand_made_protocol2_dict() {
        // {"a": 1, "b": [2.5, True]} at protocol 2, written opcode by opcode.
        let mut p = vec![0x80, 2, b'}', b'q', 0, b'('];
        p.extend([b'X', 1, 0, 0, 0, b'a', b'K', 1]);
        p.extend([b'X', 1, 0, 0, 0, b'b', b']', b'(', b'G']);
        p.extend(2.5f64.to_be_bytes());
        p.extend([0x88, b'e', b'u', b'.']);
        let v = loads(&p).unwrap();
        assert_eq!(v.get("a"), Some(&Value::Int(1)));
        assert_eq!(
            v.get("b"),
            Some(&Value::List(vec![Value::Float(2.5), Value::Bool(true)]))
        );
    }

    #[test]
    fn negative_long1() {
        // LONG1 with 2 bytes 0x00 0xff = -256.
        let v = loads(&[0x80, 2, 0x8a, 2, 0x00, 0xff, b'.']).unwrap();
        assert_eq!(v, Value::Int(-256));
    }

    #[test]
    fn errors_are_positioned_not_panics() {
        assert!(loads(b"").unwrap_err().message.contains("STOP"));
        let e = loads(&[0x80, 2, b'X', 0xff, 0xff, 0xff, 0x7f]).unwrap_err();
        assert_eq!(e.offset, 7);
        assert!(e.message.contains("truncated"), "{e}");
        let e = loads(&[0x80, 2, b'h', 3, b'.']).unwrap_err();
        assert!(e.message.contains("memo key 3"), "{e}");
        let e = loads(&[0x80, 2, 0xfe]).unwrap_err();
        assert!(e.message.contains("0xfe"), "{e}");
        assert!(loads(&[0x80, 2, b'u', b'.']).is_err());
        assert!(loads(&[0x80, 9, b'N', b'.'])
            .unwrap_err()
            .message
            .contains("protocol 9"));
    }

    #[test]
    fn self_reference_is_an_error() {
        // l = []; l.append(l)
        let v = loads(&[0x80, 2, b']', b'q', 0, b'h', 0, b'a', b'.']);
        assert!(v.unwrap_err().message.contains("self-referencing"));
    }
}
