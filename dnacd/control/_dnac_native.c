/* dnacd.control._dnac_native: the DNAC per-step kernels in C (issue 21, fourth pass).
 *
 * The pure-Python code is the reference: dnacd/control/features.py
 * (FeatureNet.forward_pure) and dnacd/control/dnac.py (DNAC._law, DNAC._outer_step).
 * Every kernel here does the same IEEE double operations in the same order with
 * the same operands on each side, and calls the libm functions Python's math
 * module calls (tanh, exp, log1p, sqrt), so its outputs are the Python code's bit
 * for bit (a NaN where Python has a NaN: which NaN's sign and payload survive
 * where two meet is the compiler's operand order, in CPython too). That holds only without contraction to FMA and without -ffast-math:
 * setup.py compiles this file with -ffp-contract=off -fno-fast-math, and
 * dnacd.control.kernels runs a start-up self-test against the Python code before
 * it lets the daemon use this module.
 *
 * The forward pass's sum follows the Python it is built for: up to 3.11 the
 * Python kernels add b + w_0 z_0 + w_1 z_1 + ... left to right; from 3.12 on
 * they are sum(map(mul, w, z), b), and sum() of floats is Neumaier's compensated
 * sum there, so this file does that sum (SUM says which; kernels.py checks it
 * against the running Python).
 *
 * No I/O, no state beyond the network's weights: pure computation, like the
 * controllers it serves.
 */
#define PY_SSIZE_T_CLEAN
#include <Python.h>
#include <math.h>
#include <string.h>

#if defined(__FAST_MATH__)
#error "dnacd.control._dnac_native must not be built with -ffast-math (the outputs must be Python's bit for bit)"
#endif

enum { ACT_TANH = 0, ACT_LOGSIGMOID, ACT_SIGMOID, ACT_RELU, ACT_LINEAR, N_ACT };
static const char *const ACT_NAMES[N_ACT] = {"tanh", "logsigmoid", "sigmoid", "relu", "linear"};

/* math.log1p's wrapper in CPython (m_log1p): a zero comes back as itself, sign kept. */
static double py_log1p(double x) {
    if (x == 0.0)
        return x;
    return log1p(x);
}

/* features._ACT_F, one case per name, same operations. */
static double activate(int act, double z) {
    switch (act) {
    case ACT_TANH:
        return tanh(z);
    case ACT_LOGSIGMOID: /* _logsigmoid_f: log(sigmoid(z)), stable for large |z| */
        if (z >= 0.0)
            return -py_log1p(exp(-z));
        return z - py_log1p(exp(z));
    case ACT_SIGMOID:
        return 0.5 * (1.0 + tanh(0.5 * z));
    case ACT_RELU:
        return z > 0.0 ? z : 0.0; /* NaN -> 0.0, as `z if z > 0.0 else 0.0` */
    default:
        return z;
    }
}

/* ---------------------------------------------------------------------------------- */
/* Net: the feature network's weights as C doubles, one object per weight set.        */

typedef struct {
    int n_in, n_out, act;
    double *w; /* n_out rows of n_in, row-major (torch Linear layout) */
    double *b; /* n_out */
} Layer;

typedef struct {
    PyObject_HEAD
    int n_layers;
    int n_in, n_out, width; /* width: the widest layer (the scratch buffers' size) */
    Layer *layers;
    double *za, *zb; /* scratch, width doubles each */
} NetObject;

static void Net_dealloc(NetObject *self) {
    if (self->layers) {
        for (int i = 0; i < self->n_layers; i++) {
            PyMem_Free(self->layers[i].w);
            PyMem_Free(self->layers[i].b);
        }
        PyMem_Free(self->layers);
    }
    PyMem_Free(self->za);
    PyMem_Free(self->zb);
    Py_TYPE(self)->tp_free((PyObject *)self);
}

/* One number as a double: a float's value directly (the per-step case), else float(v). */
static inline double as_double(PyObject *v) {
    return PyFloat_CheckExact(v) ? PyFloat_AS_DOUBLE(v) : PyFloat_AsDouble(v);
}

/* n doubles from a sequence of n numbers; -1 with an exception on error. */
static int read_doubles(PyObject *seq, Py_ssize_t n, double *out, const char *what) {
    if (PyList_CheckExact(seq) && PyList_GET_SIZE(seq) == n) { /* the per-step case: no Fast copy */
        for (Py_ssize_t i = 0; i < n; i++) {
            if (PyList_GET_SIZE(seq) != n) { /* a __float__ below may have resized it */
                PyErr_Format(PyExc_RuntimeError, "%s changed size while it was read", what);
                return -1;
            }
            PyObject *item = PyList_GET_ITEM(seq, i);
            Py_INCREF(item); /* kept alive across a __float__ that may change the list */
            double v = as_double(item);
            Py_DECREF(item);
            if (v == -1.0 && PyErr_Occurred())
                return -1;
            out[i] = v;
        }
        return 0;
    }
    if (PyTuple_CheckExact(seq) && PyTuple_GET_SIZE(seq) == n) {
        for (Py_ssize_t i = 0; i < n; i++) {
            double v = as_double(PyTuple_GET_ITEM(seq, i));
            if (v == -1.0 && PyErr_Occurred())
                return -1;
            out[i] = v;
        }
        return 0;
    }
    PyObject *fast = PySequence_Fast(seq, what);
    if (!fast)
        return -1;
    if (PySequence_Fast_GET_SIZE(fast) != n) {
        PyErr_Format(PyExc_ValueError, "%s: %zd items, need %zd", what, PySequence_Fast_GET_SIZE(fast), n);
        Py_DECREF(fast);
        return -1;
    }
    PyObject **items = PySequence_Fast_ITEMS(fast);
    for (Py_ssize_t i = 0; i < n; i++) {
        double v = PyFloat_AsDouble(items[i]);
        if (v == -1.0 && PyErr_Occurred()) {
            Py_DECREF(fast);
            return -1;
        }
        out[i] = v;
    }
    Py_DECREF(fast);
    return 0;
}

/* Net(layers): layers a sequence of (w, b, activation) per layer, w n_out rows of
 * n_in floats, b n_out floats, activation one of features.ACTIVATIONS. */
static int Net_init(NetObject *self, PyObject *args, PyObject *kwds) {
    PyObject *spec;
    static char *kwlist[] = {"layers", NULL};
    if (!PyArg_ParseTupleAndKeywords(args, kwds, "O:Net", kwlist, &spec))
        return -1;
    if (self->layers) {
        PyErr_SetString(PyExc_TypeError, "Net is built once");
        return -1;
    }
    PyObject *fast = PySequence_Fast(spec, "layers must be a sequence");
    if (!fast)
        return -1;
    Py_ssize_t n = PySequence_Fast_GET_SIZE(fast);
    if (n < 1 || n > 64) {
        Py_DECREF(fast);
        PyErr_SetString(PyExc_ValueError, "layers: need 1 to 64 layers");
        return -1;
    }
    self->layers = PyMem_Calloc((size_t)n, sizeof(Layer));
    if (!self->layers) {
        Py_DECREF(fast);
        PyErr_NoMemory();
        return -1;
    }
    self->n_layers = (int)n;
    int width = 0, prev_out = -1;
    for (Py_ssize_t i = 0; i < n; i++) {
        PyObject *w, *b;
        const char *act;
        PyObject *item = PySequence_Fast_GET_ITEM(fast, i);
        if (!PyArg_ParseTuple(item, "OOs:layer", &w, &b, &act))
            goto fail;
        Layer *L = &self->layers[i];
        L->act = -1;
        for (int a = 0; a < N_ACT; a++)
            if (strcmp(act, ACT_NAMES[a]) == 0)
                L->act = a;
        if (L->act < 0) {
            PyErr_Format(PyExc_ValueError, "layer %zd: unknown activation %s", i, act);
            goto fail;
        }
        PyObject *rows = PySequence_Fast(w, "layer weights must be a sequence of rows");
        if (!rows)
            goto fail;
        Py_ssize_t n_out = PySequence_Fast_GET_SIZE(rows);
        Py_ssize_t n_in = -1;
        if (n_out >= 1) /* each row's length is checked against the first's by read_doubles */
            n_in = PySequence_Size(PySequence_Fast_GET_ITEM(rows, 0));
        if (n_out < 1 || n_out > 4096 || n_in < 1 || n_in > 4096 || (prev_out >= 0 && n_in != prev_out)) {
            Py_DECREF(rows);
            if (!PyErr_Occurred())
                PyErr_Format(PyExc_ValueError, "layer %zd: bad shape (%zd x %zd) after a width of %d", i, n_out,
                             n_in, prev_out);
            goto fail;
        }
        L->n_in = (int)n_in;
        L->n_out = (int)n_out;
        L->w = PyMem_Malloc(sizeof(double) * (size_t)(n_in * n_out));
        L->b = PyMem_Malloc(sizeof(double) * (size_t)n_out);
        if (!L->w || !L->b) {
            Py_DECREF(rows);
            PyErr_NoMemory();
            goto fail;
        }
        for (Py_ssize_t r = 0; r < n_out; r++)
            if (read_doubles(PySequence_Fast_GET_ITEM(rows, r), n_in, L->w + r * n_in, "weight row") < 0) {
                Py_DECREF(rows);
                goto fail;
            }
        Py_DECREF(rows);
        if (read_doubles(b, n_out, L->b, "bias") < 0)
            goto fail;
        if (i == 0)
            self->n_in = (int)n_in;
        if (n_in > width)
            width = (int)n_in;
        if (n_out > width)
            width = (int)n_out;
        prev_out = (int)n_out;
    }
    Py_DECREF(fast);
    self->n_out = prev_out;
    self->width = width;
    self->za = PyMem_Malloc(sizeof(double) * (size_t)width);
    self->zb = PyMem_Malloc(sizeof(double) * (size_t)width);
    if (!self->za || !self->zb) {
        PyErr_NoMemory();
        return -1;
    }
    return 0;
fail:
    Py_DECREF(fast);
    return -1;
}

/* The forward pass into self->za / self->zb; returns the buffer holding Phi. */
static double *net_run(NetObject *self, const double *x) {
    const double *z = x;
    double *out = self->za;
    for (int l = 0; l < self->n_layers; l++) {
        const Layer *L = &self->layers[l];
        const int n_in = L->n_in;
        for (int r = 0; r < L->n_out; r++) {
            const double *w = L->w + (size_t)r * n_in;
#if PY_VERSION_HEX >= 0x030C0000
            /* sum(map(mul, w, z), b): Neumaier's sum as CPython's sum() of floats does it,
             * hi the running sum, lo the lost low-order bits, added at the end only when
             * non-zero and finite (an infinite or NaN compensation is dropped). */
            double hi = L->b[r], lo = 0.0;
            for (int j = 0; j < n_in; j++) {
                const double x = w[j] * z[j];
                const double t = hi + x;
                if (fabs(hi) >= fabs(x))
                    lo += (hi - t) + x;
                else
                    lo += (x - t) + hi;
                hi = t;
            }
            const double acc = (lo != 0.0 && isfinite(lo)) ? hi + lo : hi;
#else
            /* b + w_0 z_0 + w_1 z_1 + ...: left to right, w on the left of each product
             * (the Python kernels' order; with NaNs the operand order picks the NaN kept). */
            double acc = L->b[r];
            for (int j = 0; j < n_in; j++)
                acc = acc + w[j] * z[j];
#endif
            out[r] = activate(L->act, acc);
        }
        z = out;
        out = (out == self->za) ? self->zb : self->za;
    }
    return (double *)z;
}

static PyObject *list_of(const double *v, int n) {
    PyObject *out = PyList_New(n);
    if (!out)
        return NULL;
    for (int i = 0; i < n; i++) {
        PyObject *f = PyFloat_FromDouble(v[i]);
        if (!f) {
            Py_DECREF(out);
            return NULL;
        }
        PyList_SET_ITEM(out, i, f);
    }
    return out;
}

/* Net.forward(x) -> list of n_out floats: FeatureNet.forward_pure(x). */
static PyObject *Net_forward(NetObject *self, PyObject *x) {
    double xin[64];
    if (self->n_in > 64) {
        PyErr_SetString(PyExc_ValueError, "forward: more than 64 inputs");
        return NULL;
    }
    if (read_doubles(x, self->n_in, xin, "forward: x") < 0)
        return NULL;
    return list_of(net_run(self, xin), self->n_out);
}

/* Net.law(W, x, x_d, x_d_dot, g_hat, K, K_s) -> (phi, e0, e1, u0, u1, f0, f1): DNAC._law.
 * W: the n_out rows [w_roll, w_pitch] of W_hat; x, x_d [rad], x_d_dot [rad/s] pairs;
 * phi the feature list, e = x - x_d [rad], u the normalized torque, f = f_hat = W_hat^T Phi. */
static PyObject *Net_law(NetObject *self, PyObject *const *args, Py_ssize_t nargs) {
    if (nargs != 7) {
        PyErr_SetString(PyExc_TypeError, "law(W, x, x_d, x_d_dot, g_hat, K, K_s)");
        return NULL;
    }
    if (self->n_in != 2) {
        PyErr_SetString(PyExc_ValueError, "law: the network must take the 2 inputs x");
        return NULL;
    }
    double x[2], xd[2], xdd[2];
    if (read_doubles(args[1], 2, x, "law: x") < 0 || read_doubles(args[2], 2, xd, "law: x_d") < 0 ||
        read_doubles(args[3], 2, xdd, "law: x_d_dot") < 0)
        return NULL;
    double g = PyFloat_AsDouble(args[4]);
    if (g == -1.0 && PyErr_Occurred())
        return NULL;
    double K = PyFloat_AsDouble(args[5]);
    if (K == -1.0 && PyErr_Occurred())
        return NULL;
    double K_s = PyFloat_AsDouble(args[6]);
    if (K_s == -1.0 && PyErr_Occurred())
        return NULL;
    PyObject *W = args[0];
    if (!PyList_Check(W)) {
        PyErr_SetString(PyExc_TypeError, "law: W must be a list of [w_roll, w_pitch] lists");
        return NULL;
    }
    const double e0 = x[0] - xd[0];
    const double e1 = x[1] - xd[1];
    /* Phi into its list first: reading W below may run Python code (a non-float's
     * __float__), which could reenter this net and overwrite the scratch buffers. */
    PyObject *phil = list_of(net_run(self, x), self->n_out);
    if (!phil)
        return NULL;
    double f0 = 0.0, f1 = 0.0;
    Py_ssize_t n = PyList_GET_SIZE(W);
    if (n > self->n_out) /* zip(phi, W) */
        n = self->n_out;
    for (Py_ssize_t i = 0; i < n && i < PyList_GET_SIZE(W); i++) {
        double w[2];
        const double ph = PyFloat_AS_DOUBLE(PyList_GET_ITEM(phil, i));
        if (read_doubles(PyList_GET_ITEM(W, i), 2, w, "law: W row") < 0) {
            Py_DECREF(phil);
            return NULL;
        }
        f0 += w[0] * ph;
        f1 += w[1] * ph;
    }
    if (g == 0.0) {
        Py_DECREF(phil);
        PyErr_SetString(PyExc_ZeroDivisionError, "float division by zero");
        return NULL;
    }
    const double s0 = e0 > 0.0 ? 1.0 : (e0 < 0.0 ? -1.0 : 0.0);
    const double s1 = e1 > 0.0 ? 1.0 : (e1 < 0.0 ? -1.0 : 0.0);
    /* (-K * e0 - K_s * sgn(e0) + x_d_dot[0] - f0) / g, with -K negated first as Python parses it */
    const double u0 = ((((-K) * e0) - (K_s * s0)) + xdd[0] - f0) / g;
    const double u1 = ((((-K) * e1) - (K_s * s1)) + xdd[1] - f1) / g;
    return Py_BuildValue("(Ndddddd)", phil, e0, e1, u0, u1, f0, f1);
}

static PyMethodDef Net_methods[] = {
    {"forward", (PyCFunction)Net_forward, METH_O, "forward(x) -> Phi_hat(x) as a list of floats (FeatureNet.forward_pure)."},
    {"law", (PyCFunction)(void (*)(void))Net_law, METH_FASTCALL,
     "law(W, x, x_d, x_d_dot, g_hat, K, K_s) -> (phi, e0, e1, u0, u1, f0, f1) (DNAC._law)."},
    {NULL, NULL, 0, NULL},
};

static PyObject *Net_n_out(NetObject *self, void *closure) {
    (void)closure;
    return PyLong_FromLong(self->n_out);
}

static PyGetSetDef Net_getset[] = {
    {"n_out", (getter)Net_n_out, NULL, "number of features", NULL},
    {NULL, NULL, NULL, NULL, NULL},
};

static PyTypeObject NetType = {
    PyVarObject_HEAD_INIT(NULL, 0).tp_name = "dnacd.control._dnac_native.Net",
    .tp_basicsize = sizeof(NetObject),
    .tp_dealloc = (destructor)Net_dealloc,
    .tp_flags = Py_TPFLAGS_DEFAULT,
    .tp_doc = "Net(layers): the feature network Phi_hat on C doubles; layers = [(w, b, activation), ...].",
    .tp_methods = Net_methods,
    .tp_getset = Net_getset,
    .tp_init = (initproc)Net_init,
    .tp_new = PyType_GenericNew,
};

/* ---------------------------------------------------------------------------------- */

/* outer_step(phi, W, ke0, ke1, w_max) -> None: DNAC._outer_step, W updated in place.
 * W_hat <- Proj(W_hat + Phi [ke0, ke1]) (ke_i = outer_sign Gamma_W e_i dt), Proj onto
 * ||W_hat||_F <= w_max. */
static PyObject *outer_step(PyObject *mod, PyObject *const *args, Py_ssize_t nargs) {
    (void)mod;
    if (nargs != 5) {
        PyErr_SetString(PyExc_TypeError, "outer_step(phi, W, ke0, ke1, w_max)");
        return NULL;
    }
    PyObject *W = args[1];
    if (!PyList_Check(W)) {
        PyErr_SetString(PyExc_TypeError, "outer_step: W must be a list of [w_roll, w_pitch] lists");
        return NULL;
    }
    const double ke0 = PyFloat_AsDouble(args[2]);
    if (ke0 == -1.0 && PyErr_Occurred())
        return NULL;
    const double ke1 = PyFloat_AsDouble(args[3]);
    if (ke1 == -1.0 && PyErr_Occurred())
        return NULL;
    const double w_max = PyFloat_AsDouble(args[4]);
    if (w_max == -1.0 && PyErr_Occurred())
        return NULL;
    /* Everything is read first (a non-float's __float__ may run Python code), then
     * computed, then written: nothing is written when an input is bad. */
    PyObject *phi = PySequence_Fast(args[0], "outer_step: phi must be a sequence");
    if (!phi)
        return NULL;
    Py_ssize_t n = PySequence_Fast_GET_SIZE(phi);
    const Py_ssize_t n_rows = PyList_GET_SIZE(W);
    if (n_rows < n) /* zip(phi, W) */
        n = n_rows;
    double stack[3 * 64]; /* the per-step case (8 features) without a malloc */
    const size_t need = (size_t)(n + 2 * n_rows + 1);
    double *buf = need <= sizeof(stack) / sizeof(stack[0]) ? stack : PyMem_Malloc(sizeof(double) * need);
    if (!buf) {
        Py_DECREF(phi);
        return PyErr_NoMemory();
    }
    double *ph = buf, *w = buf + n; /* w: the rows' [w_roll, w_pitch], row-major */
    for (Py_ssize_t i = 0; i < n; i++) {
        if (PySequence_Fast_GET_SIZE(phi) <= i) {
            PyErr_SetString(PyExc_RuntimeError, "outer_step: phi changed size while it was read");
            goto fail;
        }
        ph[i] = PyFloat_AsDouble(PySequence_Fast_GET_ITEM(phi, i));
        if (ph[i] == -1.0 && PyErr_Occurred())
            goto fail;
    }
    for (Py_ssize_t i = 0; i < n_rows; i++) {
        if (PyList_GET_SIZE(W) != n_rows) {
            PyErr_SetString(PyExc_RuntimeError, "outer_step: W changed size while it was read");
            goto fail;
        }
        PyObject *row = PyList_GET_ITEM(W, i);
        if (!PyList_Check(row) || PyList_GET_SIZE(row) != 2) {
            PyErr_SetString(PyExc_TypeError, "outer_step: each row of W must be a list of 2 numbers");
            goto fail;
        }
        if (read_doubles(row, 2, w + 2 * i, "outer_step: W row") < 0)
            goto fail;
    }
    if (PyList_GET_SIZE(W) != n_rows) {
        PyErr_SetString(PyExc_RuntimeError, "outer_step: W changed size while it was read");
        goto fail;
    }
    double nn = 0.0;
    for (Py_ssize_t i = 0; i < n; i++) { /* W_hat += Gamma_W Phi e^T dt */
        const double w0 = w[2 * i] + ph[i] * ke0;
        const double w1 = w[2 * i + 1] + ph[i] * ke1;
        w[2 * i] = w0;
        w[2 * i + 1] = w1;
        nn += w0 * w0 + w1 * w1;
    }
    Py_ssize_t n_write = n;
    if (nn > w_max * w_max) { /* projection onto ||W_hat||_F <= w_max: every row */
        const double scale = w_max / sqrt(nn);
        for (Py_ssize_t i = 0; i < 2 * n_rows; i++)
            w[i] *= scale;
        n_write = n_rows;
    }
    for (Py_ssize_t i = 0; i < n_write; i++) {
        PyObject *f0 = PyFloat_FromDouble(w[2 * i]), *f1 = PyFloat_FromDouble(w[2 * i + 1]);
        if (!f0 || !f1) {
            Py_XDECREF(f0);
            Py_XDECREF(f1);
            goto fail;
        }
        PyObject *row = PyList_GET_ITEM(W, i);
        PyList_SetItem(row, 0, f0); /* steals f0; the old float's dealloc runs no Python code */
        PyList_SetItem(row, 1, f1);
    }
    if (buf != stack)
        PyMem_Free(buf);
    Py_DECREF(phi);
    Py_RETURN_NONE;
fail:
    if (buf != stack)
        PyMem_Free(buf);
    Py_DECREF(phi);
    return NULL;
}

static PyMethodDef module_methods[] = {
    {"outer_step", (PyCFunction)(void (*)(void))outer_step, METH_FASTCALL,
     "outer_step(phi, W, ke0, ke1, w_max) -> None: DNAC._outer_step on W in place."},
    {NULL, NULL, 0, NULL},
};

static struct PyModuleDef module_def = {
    PyModuleDef_HEAD_INIT, "_dnac_native",
    "The DNAC per-step kernels in C, bit for bit the pure-Python code's (see dnacd.control.kernels).", -1,
    module_methods, NULL, NULL, NULL, NULL,
};

PyMODINIT_FUNC PyInit__dnac_native(void) {
    if (PyType_Ready(&NetType) < 0)
        return NULL;
    PyObject *m = PyModule_Create(&module_def);
    if (!m)
        return NULL;
    Py_INCREF(&NetType);
    if (PyModule_AddObject(m, "Net", (PyObject *)&NetType) < 0) {
        Py_DECREF(&NetType);
        Py_DECREF(m);
        return NULL;
    }
    /* How the forward pass sums: "plain" (the Python kernels up to 3.11) or "neumaier"
     * (sum() of floats from 3.12 on); fixed by the Python this file is compiled for. */
    if (PyModule_AddStringConstant(m, "SUM", PY_VERSION_HEX >= 0x030C0000 ? "neumaier" : "plain") < 0 ||
        PyModule_AddStringConstant(m, "ACTIVATIONS", "tanh,logsigmoid,sigmoid,relu,linear") < 0) {
        Py_DECREF(m);
        return NULL;
    }
    return m;
}
