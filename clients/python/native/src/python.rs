//! The Python module `servod_marks`: numpy arrays in (by the buffer protocol, no copy of
//! the image), plain tuples and lists out. `servod_py.vision.marks` wraps it.

use pyo3::buffer::{Element, PyBuffer};
use pyo3::exceptions::PyValueError;
use pyo3::prelude::*;
use pyo3::types::PyString;

use crate::perspective::Marks;
use crate::{Grey, Mark};

/// A small C-contiguous float64 array of `len` values (any shape), copied.
fn f64s(obj: &Bound<'_, PyAny>, name: &str, len: Option<usize>) -> PyResult<Vec<f64>> {
    let buf = PyBuffer::<f64>::get(obj)?;
    let values = buf.to_vec(obj.py())?;
    match len {
        Some(n) if values.len() != n => Err(PyValueError::new_err(format!(
            "{name}: {} values, expected {n}",
            values.len()
        ))),
        _ => Ok(values),
    }
}

fn pairs(values: &[f64]) -> Vec<[f64; 2]> {
    values.chunks_exact(2).map(|p| [p[0], p[1]]).collect()
}

fn image<T: Element>(buf: &PyBuffer<T>) -> PyResult<(usize, usize)> {
    if buf.dimensions() != 2 || !buf.is_c_contiguous() {
        return Err(PyValueError::new_err("grey: a C-contiguous 2-D uint8 image"));
    }
    Ok((buf.shape()[1], buf.shape()[0]))
}

/// centroid(grey, near, half, area=None, others=None) -> (u, v, area) | str
///
/// The white mark nearest `near` (u, v) in the window of half-size `half` of the uint8
/// image `grey`, of about `area` pixels when given; `others` ((k, 2) float64) are the other
/// marks' predicted positions (a component holding one is two marks merged). A str says
/// why there is none.
#[pyfunction]
#[pyo3(signature = (grey, near, half, area=None, others=None))]
fn centroid<'py>(
    py: Python<'py>,
    grey: &Bound<'py, PyAny>,
    near: (f64, f64),
    half: i64,
    area: Option<f64>,
    others: Option<&Bound<'py, PyAny>>,
) -> PyResult<Bound<'py, PyAny>> {
    let buf = PyBuffer::<u8>::get(grey)?;
    let (width, height) = image(&buf)?;
    let others = match others {
        Some(o) => pairs(&f64s(o, "others", None)?),
        None => Vec::new(),
    };
    // SAFETY: the buffer is C-contiguous of width × height bytes and held (with the GIL)
    // until the function returns; no Python code runs meanwhile.
    let data = unsafe { std::slice::from_raw_parts(buf.buf_ptr() as *const u8, width * height) };
    let found = crate::centroid(Grey { data, width, height }, [near.0, near.1], half, area, &others);
    Ok(match found {
        Ok(Mark { u, v, area }) => (u, v, area).into_pyobject(py)?.into_any(),
        Err(miss) => PyString::new(py, miss.reason()).into_any(),
    })
}

/// perspective_offsets(centres, radii, pts, seen, areas) -> (offsets, disagrees)
///
/// centres (n, 3), radii (n,), pts (n, 2) and areas (n,) float64; `seen` has bit i set for
/// a mark seen. offsets: 2n floats (per mark, du, dv to subtract); disagrees: a plane was
/// left uncorrected because its marks' areas disagree with the target's geometry.
#[pyfunction]
fn perspective_offsets(
    centres: &Bound<'_, PyAny>,
    radii: &Bound<'_, PyAny>,
    pts: &Bound<'_, PyAny>,
    seen: u64,
    areas: &Bound<'_, PyAny>,
) -> PyResult<(Vec<f64>, bool)> {
    let radii = f64s(radii, "radii", None)?;
    let n = radii.len();
    let centres: Vec<[f64; 3]> = f64s(centres, "centres", Some(3 * n))?
        .chunks_exact(3)
        .map(|c| [c[0], c[1], c[2]])
        .collect();
    let pts = pairs(&f64s(pts, "pts", Some(2 * n))?);
    let areas = f64s(areas, "areas", Some(n))?;
    let mut offsets = vec![[0.0; 2]; n];
    let disagrees = crate::perspective_offsets(
        &Marks {
            centres: &centres,
            radii: &radii,
        },
        &pts,
        seen,
        &areas,
        &mut offsets,
    );
    Ok((offsets.into_iter().flatten().collect(), disagrees))
}

/// ellipse_centre(h, centre, radius) -> (u, v) | None
///
/// The centre of the ellipse that the homography `h` ((3, 3) float64, plane to pixels)
/// makes of the circle of `centre` (x, y) and `radius`; None for a degenerate image.
#[pyfunction]
fn ellipse_centre(h: &Bound<'_, PyAny>, centre: (f64, f64), radius: f64) -> PyResult<Option<(f64, f64)>> {
    let h = nalgebra::Matrix3::from_row_slice(&f64s(h, "h", Some(9))?);
    Ok(crate::ellipse_centre(&h, [centre.0, centre.1], radius).map(|e| (e[0], e[1])))
}

/// image_area(h, centre, radius) -> float
///
/// The image area (px²) of a small disc of `centre` (x, y) and `radius` through the
/// homography `h` ((3, 3) float64, plane to pixels).
#[pyfunction]
fn image_area(h: &Bound<'_, PyAny>, centre: (f64, f64), radius: f64) -> PyResult<f64> {
    let h = nalgebra::Matrix3::from_row_slice(&f64s(h, "h", Some(9))?);
    Ok(crate::image_area(&h, [centre.0, centre.1], radius))
}

#[pymodule]
fn servod_marks(m: &Bound<'_, PyModule>) -> PyResult<()> {
    m.add_function(wrap_pyfunction!(centroid, m)?)?;
    m.add_function(wrap_pyfunction!(perspective_offsets, m)?)?;
    m.add_function(wrap_pyfunction!(ellipse_centre, m)?)?;
    m.add_function(wrap_pyfunction!(image_area, m)?)?;
    Ok(())
}
