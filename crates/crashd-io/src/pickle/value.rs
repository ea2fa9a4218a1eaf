//! [`Value`]: the decoded form of a pickle (plain Python values, numpy arrays as [`NdArray`]) and the accessors the
//! info-pickle readers use; what the decoder produces and the encoder consumes.

/// A decoded pickle value.
#[derive(Debug, Clone, PartialEq)]
pub enum Value {
    /// `None`
    None,
    /// `bool` (also numpy bool scalars)
    Bool(bool),
    /// `int` within `i64` (also numpy integer scalars)
    Int(i64),
    /// `float` (also numpy float scalars)
    Float(f64),
    /// `str`
    Str(String),
    /// `bytes`
    Bytes(Vec<u8>),
    /// `list`
    List(Vec<Value>),
    /// `tuple`
    Tuple(Vec<Value>),
    /// `dict` (also `collections.OrderedDict`), in insertion order.
    Dict(Vec<(Value, Value)>),
    /// `numpy.ndarray`
    Array(NdArray),
}

/// A numpy array from a pickle.
#[derive(Debug, Clone, PartialEq)]
pub struct NdArray {
    /// The numpy type string as pickled (`f8`, `i4`, `U10`, `O`...).
    pub dtype: String,
    /// Shape, C order.
    pub shape: Vec<usize>,
    /// The elements.
    pub data: ArrayData,
}

/// Elements of an [`NdArray`].
#[derive(Debug, Clone, PartialEq)]
pub enum ArrayData {
    /// Numeric and bool arrays, widened to `f64`.
    Num(Vec<f64>),
    /// Fixed-width unicode (`U<n>`) or bytes (`S<n>`, decoded as latin-1) arrays.
    Str(Vec<String>),
    /// Object arrays (`O`): each element decoded as a value.
    Object(Vec<Value>),
}

impl NdArray {
    /// Number of elements.
    #[must_use]
    pub fn len(&self) -> usize {
        match &self.data {
            ArrayData::Num(v) => v.len(),
            ArrayData::Str(v) => v.len(),
            ArrayData::Object(v) => v.len(),
        }
    }
    /// Whether the array has no element.
    #[must_use]
    pub fn is_empty(&self) -> bool {
        self.len() == 0
    }
}

impl Value {
    /// The value under `key` of a dict.
    #[must_use]
    pub fn get(&self, key: &str) -> Option<&Value> {
        match self {
            Self::Dict(items) => items.iter().find(|(k, _)| matches!(k, Value::Str(s) if s == key)).map(|(_, v)| v),
            _ => None,
        }
    }
    /// A short name of the variant, for error messages.
    #[must_use]
    pub fn kind(&self) -> &'static str {
        match self {
            Self::None => "None",
            Self::Bool(_) => "bool",
            Self::Int(_) => "int",
            Self::Float(_) => "float",
            Self::Str(_) => "str",
            Self::Bytes(_) => "bytes",
            Self::List(_) => "list",
            Self::Tuple(_) => "tuple",
            Self::Dict(_) => "dict",
            Self::Array(_) => "ndarray",
        }
    }
    /// A number (int, float, bool, or a one-element numeric array).
    #[must_use]
    pub fn as_f64(&self) -> Option<f64> {
        match self {
            #[allow(clippy::cast_precision_loss)]
            Self::Int(i) => Some(*i as f64),
            Self::Float(f) => Some(*f),
            Self::Bool(b) => Some(f64::from(u8::from(*b))),
            Self::Array(NdArray { data: ArrayData::Num(v), .. }) if v.len() == 1 => Some(v[0]),
            _ => None,
        }
    }
    /// An integer (int, bool, or an integral float / one-element array).
    #[must_use]
    pub fn as_i64(&self) -> Option<i64> {
        match self {
            Self::Int(i) => Some(*i),
            Self::Bool(b) => Some(i64::from(*b)),
            other => {
                let f = other.as_f64()?;
                #[allow(clippy::cast_possible_truncation)]
                (f.fract() == 0.0 && f.abs() < 9.0e15).then_some(f as i64)
            }
        }
    }
    /// A string.
    #[must_use]
    pub fn as_str(&self) -> Option<&str> {
        match self {
            Self::Str(s) => Some(s),
            _ => None,
        }
    }
    /// Flattened numbers of a numeric array, list or tuple (nested lists allowed), with the shape found.
    #[must_use]
    pub fn as_f64_array(&self) -> Option<(Vec<usize>, Vec<f64>)> {
        match self {
            Self::Array(NdArray { shape, data: ArrayData::Num(v), .. }) => Some((shape.clone(), v.clone())),
            Self::List(items) | Self::Tuple(items) => {
                let mut out = Vec::new();
                let mut inner: Option<Vec<usize>> = None;
                for it in items {
                    if let Some(x) = it.as_f64().filter(|_| !matches!(it, Self::Array(_))) {
                        if inner.as_ref().is_some_and(|s| !s.is_empty()) {
                            return None;
                        }
                        inner = Some(Vec::new());
                        out.push(x);
                    } else {
                        let (s, v) = it.as_f64_array()?;
                        if inner.as_ref().is_some_and(|i| *i != s) {
                            return None;
                        }
                        inner = Some(s);
                        out.extend(v);
                    }
                }
                let mut shape = vec![items.len()];
                shape.extend(inner.unwrap_or_default());
                Some((shape, out))
            }
            _ => None,
        }
    }
    /// Strings of a string array, object array of str, or a list / tuple of str.
    #[must_use]
    pub fn as_str_vec(&self) -> Option<Vec<String>> {
        match self {
            Self::Array(NdArray { data: ArrayData::Str(v), .. }) => Some(v.clone()),
            Self::Array(NdArray { data: ArrayData::Object(v), .. }) | Self::List(v) | Self::Tuple(v) => {
                v.iter().map(|x| x.as_str().map(str::to_string)).collect()
            }
            _ => None,
        }
    }
}
