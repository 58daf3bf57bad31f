//! Parquet tables written with the `parquet` crate's column API: scalar columns (nullable) and
//! tensor columns (a fixed shape per row, nested lists as pyarrow writes them), no Arrow.
//!
//! Every column is `OPTIONAL`, as pyarrow writes a nullable field; a tensor of shape
//! `[d0, d1, …]` is `d0` lists of `d1` lists … of leaves, each level the standard three-level
//! `LIST` group (`optional group NAME (LIST) { repeated group list { optional … element } }`),
//! so pyarrow, pandas and Hugging Face `datasets` read it as nested lists.

use std::sync::Arc;

use parquet::basic::{LogicalType, Repetition, Type as Physical};
use parquet::data_type::{BoolType, ByteArray, ByteArrayType, DoubleType, FloatType, Int64Type};
use parquet::file::metadata::KeyValue;
use parquet::file::properties::WriterProperties;
use parquet::file::writer::SerializedFileWriter;
use parquet::schema::types::{Type, TypePtr};

use faultgrid_policy::error::{Result, WorkerError};

/// One column's values.
#[derive(Debug, Clone, PartialEq)]
pub enum Values {
    /// 64-bit integers, `None` for null.
    I64(Vec<Option<i64>>),
    /// 32-bit floats, `None` for null.
    F32(Vec<Option<f32>>),
    /// 64-bit floats, `None` for null.
    F64(Vec<Option<f64>>),
    /// Booleans, `None` for null.
    Bool(Vec<Option<bool>>),
    /// UTF-8 strings, `None` for null.
    Str(Vec<Option<String>>),
    /// A tensor of `shape` per row, its leaves row-major and rows one after another.
    Tensor {
        /// The shape of every row (at least one dimension).
        shape: Vec<usize>,
        /// The leaves.
        leaves: Leaves,
    },
}

/// A tensor column's leaves, all rows flattened.
#[derive(Debug, Clone, PartialEq)]
pub enum Leaves {
    /// `float`.
    F32(Vec<f32>),
    /// `double`.
    F64(Vec<f64>),
    /// `int64`.
    I64(Vec<i64>),
    /// `string`.
    Str(Vec<String>),
}

impl Leaves {
    fn len(&self) -> usize {
        match self {
            Leaves::F32(v) => v.len(),
            Leaves::F64(v) => v.len(),
            Leaves::I64(v) => v.len(),
            Leaves::Str(v) => v.len(),
        }
    }
}

impl Values {
    /// A tensor column of `f32` rows of one shape.
    pub fn f32_rows<const N: usize>(rows: &[[f32; N]]) -> Values {
        Values::Tensor {
            shape: vec![N],
            leaves: Leaves::F32(rows.iter().flatten().copied().collect()),
        }
    }

    fn rows(&self) -> usize {
        match self {
            Values::I64(v) => v.len(),
            Values::F32(v) => v.len(),
            Values::F64(v) => v.len(),
            Values::Bool(v) => v.len(),
            Values::Str(v) => v.len(),
            Values::Tensor { shape, leaves } => {
                let per_row: usize = shape.iter().product();
                leaves.len().checked_div(per_row).unwrap_or(0)
            }
        }
    }
}

/// A named column.
#[derive(Debug, Clone, PartialEq)]
pub struct Column {
    /// Its name.
    pub name: String,
    /// Its values.
    pub values: Values,
}

/// A column named `name`.
pub fn col(name: &str, values: Values) -> Column {
    Column {
        name: name.into(),
        values,
    }
}

fn err(e: parquet::errors::ParquetError) -> WorkerError {
    WorkerError::Export(format!("writing Parquet: {e}"))
}

fn leaf_type(name: &str, physical: Physical, logical: Option<LogicalType>) -> Result<TypePtr> {
    Type::primitive_type_builder(name, physical)
        .with_repetition(Repetition::OPTIONAL)
        .with_logical_type(logical)
        .build()
        .map(Arc::new)
        .map_err(err)
}

/// `depth` nested three-level lists around `element`, the outermost named `name`.
fn list_type(name: &str, depth: usize, element: TypePtr) -> Result<TypePtr> {
    let mut inner = element;
    for level in (0..depth).rev() {
        let repeated = Type::group_type_builder("list")
            .with_repetition(Repetition::REPEATED)
            .with_fields(vec![inner])
            .build()
            .map_err(err)?;
        inner = Arc::new(
            Type::group_type_builder(if level == 0 { name } else { "element" })
                .with_repetition(Repetition::OPTIONAL)
                .with_logical_type(Some(LogicalType::List))
                .with_fields(vec![Arc::new(repeated)])
                .build()
                .map_err(err)?,
        );
    }
    Ok(inner)
}

fn column_type(c: &Column) -> Result<TypePtr> {
    let physical = |leaves: &Leaves| match leaves {
        Leaves::F32(_) => (Physical::FLOAT, None),
        Leaves::F64(_) => (Physical::DOUBLE, None),
        Leaves::I64(_) => (Physical::INT64, None),
        Leaves::Str(_) => (Physical::BYTE_ARRAY, Some(LogicalType::String)),
    };
    match &c.values {
        Values::I64(_) => leaf_type(&c.name, Physical::INT64, None),
        Values::F32(_) => leaf_type(&c.name, Physical::FLOAT, None),
        Values::F64(_) => leaf_type(&c.name, Physical::DOUBLE, None),
        Values::Bool(_) => leaf_type(&c.name, Physical::BOOLEAN, None),
        Values::Str(_) => leaf_type(&c.name, Physical::BYTE_ARRAY, Some(LogicalType::String)),
        Values::Tensor { shape, leaves } => {
            if shape.is_empty() || shape.contains(&0) {
                return Err(WorkerError::Export(format!(
                    "column {}: a tensor of shape {shape:?}",
                    c.name
                )));
            }
            let (p, l) = physical(leaves);
            list_type(&c.name, shape.len(), leaf_type("element", p, l)?)
        }
    }
}

/// Repetition levels of one tensor row of `shape`: 0 for the first leaf, else 1 + the outermost
/// dimension whose index moves at that leaf.
fn repetition_levels(shape: &[usize]) -> Vec<i16> {
    let n: usize = shape.iter().product();
    let strides: Vec<usize> = (0..shape.len())
        .map(|d| shape[d + 1..].iter().product())
        .collect();
    (0..n)
        .map(|i| {
            if i == 0 {
                0
            } else {
                let d = strides
                    .iter()
                    .position(|s| i % s == 0)
                    .expect("BUG: the innermost stride is 1");
                1 + d as i16
            }
        })
        .collect()
}

/// A Parquet file of `columns`, `rows` rows each, in one row group, with `metadata` as the
/// file's key-value metadata.
pub fn write_parquet(
    columns: &[Column],
    rows: usize,
    metadata: &[(String, String)],
) -> Result<Vec<u8>> {
    for c in columns {
        if c.values.rows() != rows {
            return Err(WorkerError::Export(format!(
                "column {} has {} rows, the table {rows}",
                c.name,
                c.values.rows()
            )));
        }
    }
    let fields = columns
        .iter()
        .map(column_type)
        .collect::<Result<Vec<_>>>()?;
    let schema = Type::group_type_builder("schema")
        .with_fields(fields)
        .build()
        .map_err(err)?;
    let kv: Vec<KeyValue> = metadata
        .iter()
        .map(|(k, v)| KeyValue::new(k.clone(), v.clone()))
        .collect();
    let props = WriterProperties::builder()
        .set_created_by(format!("faultgrid {}", env!("CARGO_PKG_VERSION")))
        .set_key_value_metadata((!kv.is_empty()).then_some(kv))
        .build();
    let mut out = Vec::new();
    let mut w =
        SerializedFileWriter::new(&mut out, Arc::new(schema), Arc::new(props)).map_err(err)?;
    let mut group = w.next_row_group().map_err(err)?;
    for c in columns {
        let mut cw = group
            .next_column()
            .map_err(err)?
            .expect("BUG: one writer per column");
        macro_rules! put {
            ($ty:ty, $v:expr, $map:expr) => {{
                let defs: Vec<i16> = $v.iter().map(|x| i16::from(x.is_some())).collect();
                let present: Vec<_> = $v.iter().flatten().map($map).collect();
                cw.typed::<$ty>()
                    .write_batch(&present, Some(&defs), None)
                    .map_err(err)?;
            }};
        }
        macro_rules! put_tensor {
            ($ty:ty, $v:expr, $shape:expr, $map:expr) => {{
                let per_row = repetition_levels($shape);
                let reps: Vec<i16> = per_row.iter().copied().cycle().take($v.len()).collect();
                // Every level present: an optional list, its repeated group, per dimension,
                // then the optional leaf.
                let defs = vec![1 + 2 * $shape.len() as i16; $v.len()];
                let present: Vec<_> = $v.iter().map($map).collect();
                cw.typed::<$ty>()
                    .write_batch(&present, Some(&defs), Some(&reps))
                    .map_err(err)?;
            }};
        }
        match &c.values {
            Values::I64(v) => put!(Int64Type, v, |x: &i64| *x),
            Values::F32(v) => put!(FloatType, v, |x: &f32| *x),
            Values::F64(v) => put!(DoubleType, v, |x: &f64| *x),
            Values::Bool(v) => put!(BoolType, v, |x: &bool| *x),
            Values::Str(v) => put!(ByteArrayType, v, |x: &String| ByteArray::from(x.as_str())),
            Values::Tensor { shape, leaves } => match leaves {
                Leaves::F32(v) => put_tensor!(FloatType, v, shape, |x: &f32| *x),
                Leaves::F64(v) => put_tensor!(DoubleType, v, shape, |x: &f64| *x),
                Leaves::I64(v) => put_tensor!(Int64Type, v, shape, |x: &i64| *x),
                Leaves::Str(v) => {
                    put_tensor!(ByteArrayType, v, shape, |x: &String| ByteArray::from(
                        x.as_str()
                    ))
                }
            },
        }
        cw.close().map_err(err)?;
    }
    let written = group.close().map_err(err)?.num_rows();
    debug_assert_eq!(written as usize, rows);
    w.close().map_err(err)?;
    Ok(out)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn repetition_levels_start_a_new_list_at_the_outermost_moving_dimension() {
        assert_eq!(repetition_levels(&[3]), vec![0, 1, 1]);
        assert_eq!(repetition_levels(&[3, 1, 1]), vec![0, 1, 1]);
        assert_eq!(repetition_levels(&[2, 3]), vec![0, 2, 2, 1, 2, 2]);
    }

    #[test]
    fn a_table_with_scalars_and_tensors_reads_back() {
        use parquet::file::reader::{FileReader, SerializedFileReader};
        let columns = vec![
            col("i", Values::I64(vec![Some(1), None])),
            col("t", Values::F32(vec![Some(0.5), Some(1.0)])),
            col("v", Values::f32_rows(&[[1.0, 2.0, 3.0], [4.0, 5.0, 6.0]])),
            col(
                "img",
                Values::Tensor {
                    shape: vec![3, 1, 1],
                    leaves: Leaves::F64(vec![0.1, 0.2, 0.3, 0.4, 0.5, 0.6]),
                },
            ),
            col(
                "tasks",
                Values::Tensor {
                    shape: vec![1],
                    leaves: Leaves::Str(vec!["a".into(), "b".into()]),
                },
            ),
        ];
        let bytes = write_parquet(&columns, 2, &[("k".into(), "v".into())]).unwrap();
        let r = SerializedFileReader::new(bytes::Bytes::from(bytes)).unwrap();
        assert_eq!(r.metadata().file_metadata().num_rows(), 2);
        let kv = r.metadata().file_metadata().key_value_metadata().unwrap();
        assert_eq!(kv[0].value.as_deref(), Some("v"));
        let rows: Vec<String> = r
            .get_row_iter(None)
            .unwrap()
            .map(|row| row.unwrap().to_string())
            .collect();
        assert_eq!(
            rows,
            vec![
                "{i: 1, t: 0.5, v: [1.0, 2.0, 3.0], img: [[[0.1]], [[0.2]], [[0.3]]], tasks: [\"a\"]}",
                "{i: null, t: 1.0, v: [4.0, 5.0, 6.0], img: [[[0.4]], [[0.5]], [[0.6]]], tasks: [\"b\"]}",
            ]
        );
        assert!(
            write_parquet(&columns, 3, &[]).is_err(),
            "row counts are checked"
        );
    }
}
