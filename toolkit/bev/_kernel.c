/* One-pass LiDAR BEV rasteriser behind topotraj.toolkit.bev.rasterize (SPEC §4).
 *
 * The semantics are those of rasterize_reference in __init__.py, and tests/test_bev.py checks the
 * two for bitwise equality. The Python wrapper validates shapes, dtypes and the grid; this file only
 * re-checks what it needs to stay memory-safe.
 *
 * Why the results are identical and not just close: everything is done in double precision with the
 * reference's operations in the reference's order.
 *   col = floor((x - xmin) / cell), row = floor((ymax - y) / cell). These are true divisions, not a
 *     multiplication by 1/cell, which would move points that lie on cell edges. A point that passes
 *     the inclusive range test has a non-negative quotient, so truncation toward zero is the floor.
 *   The intensity sum is accumulated in point order in double, as np.bincount does.
 *   height = (z - zmin) / (zmax - zmin) is monotone in z, so for float32 input the kernel keeps the
 *     cell's maximum z (exact in float32) and divides once per occupied cell. The maximum of the
 *     rounded values equals the rounding of the maximum. float64 input keeps the per-point division.
 *   density = lut[min(n, len - 1)]. numpy computes the table in the wrapper, so its log is the one
 *     the reference uses.
 * NaN coordinates fail every comparison of the range test and drop out there. An infinite coordinate
 * is outside the range. The intensity gets an explicit finiteness test.
 */
#define PY_SSIZE_T_CLEAN
#include <Python.h>
#include <math.h>
#include <stdint.h>
#include <stdlib.h>
#include <string.h>

typedef struct {
    double x_min, y_min, z_min, x_max, y_max, z_max, cell;
    Py_ssize_t height, width;
} grid_t;

/* Cell index of a point, or -1 when the point is dropped. Bitwise & rather than && gives one
 * well-predicted branch instead of seven. fabs(i) < INFINITY is false for NaN and for ±inf. */
static inline Py_ssize_t cell_of(const grid_t *g, double x, double y, double z, double i)
{
    int keep = (x >= g->x_min) & (x <= g->x_max) & (y >= g->y_min) & (y <= g->y_max) &
               (z >= g->z_min) & (z <= g->z_max) & (fabs(i) < INFINITY);
    if (!keep)
        return -1;
    Py_ssize_t col = (Py_ssize_t)((x - g->x_min) / g->cell);
    Py_ssize_t row = (Py_ssize_t)((g->y_max - y) / g->cell);
    col = col > g->width - 1 ? g->width - 1 : col;
    row = row > g->height - 1 ? g->height - 1 : row;
    return row * g->width + col;
}

static int check_f32(const Py_buffer *b)
{
    return b->itemsize == 4 && b->format != NULL && strcmp(b->format, "f") == 0;
}

static PyObject *rasterize_into(PyObject *Py_UNUSED(self), PyObject *args)
{
    PyObject *points_obj, *out_obj, *lut_obj;
    grid_t g;
    double intensity_max;
    if (!PyArg_ParseTuple(args, "OOOddddddddnn", &points_obj, &out_obj, &lut_obj, &g.x_min, &g.y_min,
                          &g.z_min, &g.x_max, &g.y_max, &g.z_max, &g.cell, &intensity_max, &g.height,
                          &g.width))
        return NULL;
    if (!(g.cell > 0) || g.height < 1 || g.width < 1 || g.height > PY_SSIZE_T_MAX / g.width / 3) {
        PyErr_SetString(PyExc_ValueError, "invalid grid passed to the BEV kernel");
        return NULL;
    }
    Py_buffer pts, out, lut;
    if (PyObject_GetBuffer(points_obj, &pts, PyBUF_C_CONTIGUOUS | PyBUF_FORMAT) < 0)
        return NULL;
    if (PyObject_GetBuffer(out_obj, &out, PyBUF_C_CONTIGUOUS | PyBUF_FORMAT | PyBUF_WRITABLE) < 0) {
        PyBuffer_Release(&pts);
        return NULL;
    }
    if (PyObject_GetBuffer(lut_obj, &lut, PyBUF_C_CONTIGUOUS | PyBUF_FORMAT) < 0) {
        PyBuffer_Release(&pts);
        PyBuffer_Release(&out);
        return NULL;
    }

    PyObject *result = NULL;
    double *sum = NULL;
    uint32_t *count = NULL;
    const Py_ssize_t cells = g.height * g.width;
    const int is_f32 = check_f32(&pts);
    const int is_f64 = pts.itemsize == 8 && pts.format != NULL && strcmp(pts.format, "d") == 0;
    if (!(is_f32 || is_f64) || pts.ndim != 2 || pts.shape[1] != 4) {
        PyErr_SetString(PyExc_TypeError, "points must be a C-contiguous (N, 4) float32 or float64 array");
        goto done;
    }
    if (!check_f32(&out) || out.len != 3 * cells * 4) {
        PyErr_SetString(PyExc_TypeError, "out must be a C-contiguous float32 array of 3*H*W values");
        goto done;
    }
    if (!check_f32(&lut) || lut.len < 4) {
        PyErr_SetString(PyExc_TypeError, "lut must be a non-empty float32 array");
        goto done;
    }
    sum = (double *)calloc((size_t)cells, sizeof(double));
    count = (uint32_t *)calloc((size_t)cells, sizeof(uint32_t));
    if (sum == NULL || count == NULL) {
        PyErr_NoMemory();
        goto done;
    }

    const Py_ssize_t n = pts.shape[0];
    const Py_ssize_t lut_last = lut.len / 4 - 1;
    const float *tab = (const float *)lut.buf;
    float *o_int = (float *)out.buf;
    float *o_hgt = o_int + cells; /* first the cell's max z (float32 input) or max height (float64) */
    float *o_den = o_int + 2 * cells;
    const double z_span = g.z_max - g.z_min;

    Py_BEGIN_ALLOW_THREADS
    if (is_f32) {
        for (Py_ssize_t c = 0; c < cells; c++)
            o_hgt[c] = -INFINITY;
        const float *p = (const float *)pts.buf;
        for (Py_ssize_t k = 0; k < n; k++, p += 4) {
            Py_ssize_t idx = cell_of(&g, p[0], p[1], p[2], p[3]);
            if (idx < 0)
                continue;
            sum[idx] += (double)p[3];
            count[idx] += 1;
            float zc = o_hgt[idx];
            o_hgt[idx] = p[2] > zc ? p[2] : zc;
        }
    } else {
        memset(o_hgt, 0, (size_t)cells * sizeof(float));
        const double *p = (const double *)pts.buf;
        for (Py_ssize_t k = 0; k < n; k++, p += 4) {
            Py_ssize_t idx = cell_of(&g, p[0], p[1], p[2], p[3]);
            if (idx < 0)
                continue;
            sum[idx] += p[3];
            count[idx] += 1;
            float h = (float)((p[2] - g.z_min) / z_span);
            float hc = o_hgt[idx];
            o_hgt[idx] = h > hc ? h : hc;
        }
    }
    for (Py_ssize_t c = 0; c < cells; c++) {
        uint32_t m = count[c];
        o_int[c] = m ? (float)((sum[c] / (double)m) / intensity_max) : 0.0f;
        if (is_f32)
            o_hgt[c] = m ? (float)(((double)o_hgt[c] - g.z_min) / z_span) : 0.0f;
        o_den[c] = tab[(Py_ssize_t)m < lut_last ? (Py_ssize_t)m : lut_last];
    }
    Py_END_ALLOW_THREADS

    result = Py_None;
    Py_INCREF(result);
done:
    free(sum);
    free(count);
    PyBuffer_Release(&pts);
    PyBuffer_Release(&out);
    PyBuffer_Release(&lut);
    return result;
}

static PyMethodDef methods[] = {
    {"rasterize_into", rasterize_into, METH_VARARGS,
     "rasterize_into(points, out, lut, xmin, ymin, zmin, xmax, ymax, zmax, cell, intensity_max, H, W)\n\n"
     "Fill the float32 (3, H, W) array `out` from C-contiguous (N, 4) float32/float64 `points`.\n"
     "Private: call topotraj.toolkit.bev.rasterize, which validates the arguments."},
    {NULL, NULL, 0, NULL},
};

static struct PyModuleDef module = {
    PyModuleDef_HEAD_INIT, "_kernel", "C kernel of topotraj.toolkit.bev (one pass over the points).", -1,
    methods, NULL, NULL, NULL, NULL,
};

PyMODINIT_FUNC PyInit__kernel(void) { return PyModule_Create(&module); }
