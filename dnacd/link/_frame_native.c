/* dnacd.link._frame_native: the hot path's MAVLink framing in C (issue 21, sixth pass).
 *
 * The pure-Python code is the reference: dnacd/link/fastcodec.py (FastParser.parse's
 * unkeyed path, FastEncoder._frame's unsigned path). This file does the same steps in
 * the same order for the frames it takes, so the results are the same:
 *
 *   Scanner(specs, target_system, target_component, ignore_crc)
 *       specs: a sequence of (msgid, crc_extra, payload_size, struct_format, make), one per
 *       hot message; make(seq, src, comp, signed, fields) builds the decoded message from
 *       the flat tuple struct.unpack(struct_format, payload) would give.
 *   Scanner.scan(buf, i, out, seqs) -> (i, crc_errors, bad_frames, foreign_frames,
 *                                       signed_seen, slow_end)
 *       frames buf from index i the way FastParser.parse does for a link without a
 *       signing key: a run of non-marker bytes is one bad frame, a frame is taken when its
 *       length (+13 when signed) is there, an unknown incompatibility flag rejects it; a
 *       hot frame's CRC (with CRC_EXTRA), its source and its fields are done here, and an
 *       accepted one is appended to out (its sequence number to seqs). It stops at the
 *       end of the whole frames (i: where an incomplete one starts, or len(buf);
 *       slow_end = -1) or at a frame that is not hot (i: its start, slow_end: its end),
 *       which the caller decodes with pymavlink and then calls scan again after it.
 *       signed_seen: hot frames flagged signed that passed their CRC (the caller adds
 *       them to pymavlink's signing.sig_count, as the Python path does).
 *   frame(payload, seq, sysid, compid, msgid, crc_extra, v2) -> bytes
 *       an unsigned frame as pymavlink's MAVLink.send writes it: MAVLink 2 with its
 *       trailing zero bytes cut (at least one byte kept), or MAVLink 1 (v2 false).
 *
 * Field values come from CPython's own PyFloat_Unpack4/8 and PyLong constructors, which
 * struct.unpack uses: a NaN payload or a signalling NaN comes out as struct gives it.
 * Keyed (signing) links stay on the Python path (fastcodec.py): the signature's
 * SHA-256 and pymavlink's signing state live there. tests/daemon/test_fastcodec_equivalence.py
 * proves both paths against pymavlink; dnacd/link/native.py runs a start-up self-test
 * and chooses this module at run time only when it passes.
 */
#define PY_SSIZE_T_CLEAN
#include <Python.h>
#include <stdint.h>
#include <string.h>

#define V1 0xFE
#define V2 0xFD
#define IFLAG_SIGNED 0x01
#define SIGNATURE_LEN 13
#define MAX_FIELDS 96 /* wire scalars of one message (arrays expanded); MAVLink payloads are <= 255 bytes */
#define MAX_SPECS 64

static uint16_t crc_table[256];

static void make_crc_table(void) {
    for (int b = 0; b < 256; b++) {
        unsigned tmp = (unsigned)b;
        tmp = (tmp ^ (tmp << 4)) & 0xFF;
        crc_table[b] = (uint16_t)(((tmp << 8) ^ (tmp << 3) ^ (tmp >> 4)) & 0xFFFF);
    }
}

/* CRC-16/MCRF4XX (MAVLink's X.25) of p[0..n) from crc, then one step of crc_extra. */
static uint16_t crc_x25(const uint8_t *p, Py_ssize_t n, uint8_t extra) {
    uint16_t crc = 0xFFFF;
    for (Py_ssize_t k = 0; k < n; k++)
        crc = (uint16_t)((crc >> 8) ^ crc_table[(p[k] ^ crc) & 0xFF]);
    return (uint16_t)((crc >> 8) ^ crc_table[(extra ^ crc) & 0xFF]);
}

typedef struct {
    uint32_t msgid;
    uint8_t extra;
    Py_ssize_t size;          /* the payload's full size (struct's calcsize) */
    int nfields;              /* wire scalars */
    char codes[MAX_FIELDS];   /* one struct code per scalar: B b H h I i Q q f d */
    PyObject *make;           /* owned */
} Spec;

typedef struct {
    PyObject_HEAD
    Spec specs[MAX_SPECS];
    int nspecs;
    int16_t index[256];       /* msgid < 256 -> spec, -1 none */
    int target_system, target_component, ignore_crc;
} Scanner;

static int code_size(char c) {
    switch (c) {
    case 'B': case 'b': return 1;
    case 'H': case 'h': return 2;
    case 'I': case 'i': case 'f': return 4;
    case 'Q': case 'q': case 'd': return 8;
    default: return 0;
    }
}

/* A struct format of pymavlink's ('<' then codes with optional repeat counts) into
 * spec->codes; -1 with an exception on anything else (char fields are not hot). */
static int compile_format(Spec *s, const char *fmt) {
    if (*fmt != '<') {
        PyErr_Format(PyExc_ValueError, "struct format %s: not little-endian", fmt);
        return -1;
    }
    Py_ssize_t size = 0;
    int n = 0;
    for (const char *q = fmt + 1; *q;) {
        long rep = 1;
        if (*q >= '0' && *q <= '9') {
            rep = 0;
            while (*q >= '0' && *q <= '9' && rep < 1000)
                rep = rep * 10 + (*q++ - '0');
        }
        int w = code_size(*q);
        if (w == 0 || n + rep > MAX_FIELDS) {
            PyErr_Format(PyExc_ValueError, "struct format %s: code %c or field count not supported", fmt,
                         *q ? *q : '?');
            return -1;
        }
        for (long r = 0; r < rep; r++)
            s->codes[n++] = *q;
        size += w * rep;
        q++;
    }
    s->nfields = n;
    if (size != s->size) {
        PyErr_Format(PyExc_ValueError, "struct format %s is %zd bytes, the spec says %zd", fmt, size, s->size);
        return -1;
    }
    return 0;
}

static void Scanner_dealloc(Scanner *self) {
    for (int k = 0; k < self->nspecs; k++)
        Py_XDECREF(self->specs[k].make);
    Py_TYPE(self)->tp_free((PyObject *)self);
}

static int Scanner_init(Scanner *self, PyObject *args, PyObject *kw) {
    PyObject *specs;
    int ts, tc, ignore;
    static char *names[] = {"specs", "target_system", "target_component", "ignore_crc", NULL};
    if (!PyArg_ParseTupleAndKeywords(args, kw, "Oiip", names, &specs, &ts, &tc, &ignore))
        return -1;
    for (int k = 0; k < self->nspecs; k++)
        Py_CLEAR(self->specs[k].make);
    self->nspecs = 0;
    for (int k = 0; k < 256; k++)
        self->index[k] = -1;
    self->target_system = ts;
    self->target_component = tc;
    self->ignore_crc = ignore;
    PyObject *seq = PySequence_Fast(specs, "specs must be a sequence");
    if (seq == NULL)
        return -1;
    Py_ssize_t n = PySequence_Fast_GET_SIZE(seq);
    if (n > MAX_SPECS) {
        Py_DECREF(seq);
        PyErr_Format(PyExc_ValueError, "at most %d hot messages, got %zd", MAX_SPECS, n);
        return -1;
    }
    for (Py_ssize_t k = 0; k < n; k++) {
        unsigned long mid;
        int extra;
        Py_ssize_t size;
        const char *fmt;
        PyObject *make;
        if (!PyArg_ParseTuple(PySequence_Fast_GET_ITEM(seq, k), "kinsO", &mid, &extra, &size, &fmt, &make))
            goto fail;
        Spec *s = &self->specs[self->nspecs];
        s->msgid = (uint32_t)mid;
        s->extra = (uint8_t)extra;
        s->size = size;
        s->make = NULL;
        if (size < 0 || size > 255 || mid > 0xFFFFFF || extra < 0 || extra > 255 || !PyCallable_Check(make)) {
            PyErr_Format(PyExc_ValueError, "bad spec for msgid %lu", mid);
            goto fail;
        }
        if (compile_format(s, fmt) < 0)
            goto fail;
        Py_INCREF(make);
        s->make = make;
        if (mid < 256)
            self->index[mid] = (int16_t)self->nspecs;
        self->nspecs++;
    }
    Py_DECREF(seq);
    return 0;
fail:
    Py_DECREF(seq);
    return -1;
}

static const Spec *lookup(const Scanner *self, uint32_t mid) {
    if (mid < 256) {
        int k = self->index[mid];
        return (k < 0 || k >= self->nspecs) ? NULL : &self->specs[k]; /* (a Scanner never initialised has none) */
    }
    for (int k = 0; k < self->nspecs; k++)
        if (self->specs[k].msgid == mid)
            return &self->specs[k];
    return NULL;
}

/* The flat tuple struct.unpack(spec's format, p[0..size)) gives. */
static PyObject *unpack(const Spec *s, const uint8_t *p) {
    PyObject *t = PyTuple_New(s->nfields);
    if (t == NULL)
        return NULL;
    for (int k = 0; k < s->nfields; k++) {
        PyObject *v;
        switch (s->codes[k]) {
        case 'B': v = PyLong_FromLong(p[0]); p += 1; break;
        case 'b': v = PyLong_FromLong((int8_t)p[0]); p += 1; break;
        case 'H': { uint16_t x; memcpy(&x, p, 2); v = PyLong_FromLong(x); p += 2; break; }
        case 'h': { int16_t x; memcpy(&x, p, 2); v = PyLong_FromLong(x); p += 2; break; }
        case 'I': { uint32_t x; memcpy(&x, p, 4); v = PyLong_FromUnsignedLong(x); p += 4; break; }
        case 'i': { int32_t x; memcpy(&x, p, 4); v = PyLong_FromLong(x); p += 4; break; }
        case 'Q': { uint64_t x; memcpy(&x, p, 8); v = PyLong_FromUnsignedLongLong(x); p += 8; break; }
        case 'q': { int64_t x; memcpy(&x, p, 8); v = PyLong_FromLongLong(x); p += 8; break; }
        case 'f': { double x = PyFloat_Unpack4((const char *)p, 1); v = (x == -1.0 && PyErr_Occurred()) ? NULL : PyFloat_FromDouble(x); p += 4; break; }
        default: { double x = PyFloat_Unpack8((const char *)p, 1); v = (x == -1.0 && PyErr_Occurred()) ? NULL : PyFloat_FromDouble(x); p += 8; break; }
        }
        if (v == NULL) {
            Py_DECREF(t);
            return NULL;
        }
        PyTuple_SET_ITEM(t, k, v);
    }
    return t;
}

static PyObject *Scanner_scan(Scanner *self, PyObject *const *args, Py_ssize_t nargs) {
    if (nargs != 4 || !PyList_Check(args[2]) || !PyList_Check(args[3])) {
        PyErr_SetString(PyExc_TypeError, "scan(buf, i, out: list, seqs: list)");
        return NULL;
    }
    Py_ssize_t i = PyLong_AsSsize_t(args[1]);
    if (i == -1 && PyErr_Occurred())
        return NULL;
    Py_buffer view;
    if (PyObject_GetBuffer(args[0], &view, PyBUF_SIMPLE) < 0)
        return NULL;
    PyObject *out = args[2], *seqs = args[3];
    const uint8_t *p = (const uint8_t *)view.buf;
    const Py_ssize_t n = view.len;
    long crc_err = 0, bad = 0, foreign = 0, signed_seen = 0;
    Py_ssize_t slow_end = -1;
    uint8_t padded[256];
    if (i < 0)
        i = 0;
    while (i < n) {
        const uint8_t b0 = p[i];
        Py_ssize_t hl;
        if (b0 == V2) {
            hl = 10;
        } else if (b0 == V1) {
            hl = 6;
        } else { /* a run of non-marker bytes: one BAD_DATA "Bad prefix" in pymavlink */
            Py_ssize_t j = i + 1;
            while (j < n && p[j] != V1 && p[j] != V2)
                j++;
            bad++;
            i = j;
            continue;
        }
        if (n - i < 3)
            break;
        const Py_ssize_t mlen = p[i + 1];
        const uint8_t flags = hl == 10 ? p[i + 2] : 0;
        Py_ssize_t size = mlen + hl + 2;
        if (flags & IFLAG_SIGNED)
            size += SIGNATURE_LEN;
        if (n - i < size)
            break;
        const Py_ssize_t start = i;
        i += size;
        if (flags & ~IFLAG_SIGNED) { /* unknown incompatibility flags: "invalid incompat_flags" */
            bad++;
            continue;
        }
        const uint8_t *f = p + start;
        uint8_t seq, src, comp;
        uint32_t mid;
        if (hl == 10) {
            seq = f[4]; src = f[5]; comp = f[6];
            mid = (uint32_t)f[7] | ((uint32_t)f[8] << 8) | ((uint32_t)f[9] << 16);
        } else {
            seq = f[2]; src = f[3]; comp = f[4]; mid = f[5];
        }
        const Spec *s = lookup(self, mid);
        if (s == NULL) { /* every other message: the caller's (pymavlink's decode) */
            slow_end = i;
            i = start;
            break;
        }
        const Py_ssize_t pend = hl + mlen; /* payload end = CRC start, from the frame's start */
        const uint16_t c = crc_x25(f + 1, pend - 1, s->extra);
        if (c != (uint16_t)(f[pend] | (f[pend + 1] << 8)) && !self->ignore_crc) {
            crc_err++;
            continue;
        }
        if (flags & IFLAG_SIGNED)
            signed_seen++;
        if (src != self->target_system || comp != self->target_component) {
            foreign++;
            continue;
        }
        const uint8_t *payload = f + hl;
        if (mlen < s->size) { /* MAVLink 2 zero-truncated payload: zero padded, as pymavlink does */
            memset(padded, 0, (size_t)s->size);
            memcpy(padded, payload, (size_t)mlen);
            payload = padded;
        }
        PyObject *t = unpack(s, payload);
        if (t == NULL)
            goto error;
        PyObject *seqo = PyLong_FromLong(seq);
        if (seqo == NULL) {
            Py_DECREF(t);
            goto error;
        }
        PyObject *margs[5] = {seqo, NULL, NULL, Py_False, t};
        margs[1] = PyLong_FromLong(src);
        margs[2] = PyLong_FromLong(comp);
        PyObject *m = (margs[1] && margs[2]) ? PyObject_Vectorcall(s->make, margs, 5, NULL) : NULL;
        Py_XDECREF(margs[1]);
        Py_XDECREF(margs[2]);
        Py_DECREF(t);
        if (m == NULL || PyList_Append(seqs, seqo) < 0 || PyList_Append(out, m) < 0) {
            Py_XDECREF(m);
            Py_DECREF(seqo);
            goto error;
        }
        Py_DECREF(m);
        Py_DECREF(seqo);
    }
    PyBuffer_Release(&view);
    return Py_BuildValue("(nlllln)", i, crc_err, bad, foreign, signed_seen, slow_end);
error:
    PyBuffer_Release(&view);
    return NULL;
}

static PyMethodDef Scanner_methods[] = {
    {"scan", (PyCFunction)(void (*)(void))Scanner_scan, METH_FASTCALL,
     "scan(buf, i, out, seqs) -> (i, crc_errors, bad_frames, foreign_frames, signed_seen, slow_end)"},
    {NULL, NULL, 0, NULL},
};

static PyTypeObject ScannerType = {
    PyVarObject_HEAD_INIT(NULL, 0)
    .tp_name = "dnacd.link._frame_native.Scanner",
    .tp_basicsize = sizeof(Scanner),
    .tp_flags = Py_TPFLAGS_DEFAULT,
    .tp_doc = "The hot messages' receive framing of one link without a signing key (see the module's contract).",
    .tp_new = PyType_GenericNew,
    .tp_init = (initproc)Scanner_init,
    .tp_dealloc = (destructor)Scanner_dealloc,
    .tp_methods = Scanner_methods,
};

static PyObject *frame(PyObject *mod, PyObject *args) {
    Py_buffer pl;
    int seq, sysid, compid, extra, v2;
    unsigned long mid;
    (void)mod;
    if (!PyArg_ParseTuple(args, "y*iiikip", &pl, &seq, &sysid, &compid, &mid, &extra, &v2))
        return NULL;
    const uint8_t *payload = (const uint8_t *)pl.buf;
    Py_ssize_t plen = pl.len;
    if (plen > 255 || seq < 0 || seq > 255 || sysid < 0 || sysid > 255 || compid < 0 || compid > 255 ||
        extra < 0 || extra > 255 || mid > (v2 ? 0xFFFFFFUL : 0xFFUL)) {
        PyBuffer_Release(&pl);
        PyErr_SetString(PyExc_ValueError, "frame: a field out of its range (struct.error in the Python path)");
        return NULL;
    }
    uint8_t buf[10 + 255 + 2];
    Py_ssize_t hl;
    if (v2) {
        while (plen > 1 && payload[plen - 1] == 0) /* MAVLink 2 trailing-zero truncation */
            plen--;
        hl = 10;
        buf[0] = V2; buf[1] = (uint8_t)plen; buf[2] = 0; buf[3] = 0; buf[4] = (uint8_t)seq;
        buf[5] = (uint8_t)sysid; buf[6] = (uint8_t)compid;
        buf[7] = (uint8_t)(mid & 0xFF); buf[8] = (uint8_t)((mid >> 8) & 0xFF); buf[9] = (uint8_t)(mid >> 16);
    } else {
        hl = 6;
        buf[0] = V1; buf[1] = (uint8_t)plen; buf[2] = (uint8_t)seq; buf[3] = (uint8_t)sysid;
        buf[4] = (uint8_t)compid; buf[5] = (uint8_t)mid;
    }
    memcpy(buf + hl, payload, (size_t)plen);
    PyBuffer_Release(&pl);
    const uint16_t c = crc_x25(buf + 1, hl - 1 + plen, (uint8_t)extra);
    buf[hl + plen] = (uint8_t)(c & 0xFF);
    buf[hl + plen + 1] = (uint8_t)(c >> 8);
    return PyBytes_FromStringAndSize((const char *)buf, hl + plen + 2);
}

static PyObject *crc(PyObject *mod, PyObject *args) {
    Py_buffer b;
    int extra;
    (void)mod;
    if (!PyArg_ParseTuple(args, "y*i", &b, &extra))
        return NULL;
    uint16_t c = crc_x25((const uint8_t *)b.buf, b.len, (uint8_t)extra);
    PyBuffer_Release(&b);
    return PyLong_FromLong(c);
}

static PyMethodDef module_methods[] = {
    {"frame", frame, METH_VARARGS,
     "frame(payload, seq, sysid, compid, msgid, crc_extra, v2) -> bytes of the unsigned frame"},
    {"crc", crc, METH_VARARGS, "crc(data, crc_extra) -> X.25 CRC of data, then the CRC_EXTRA step"},
    {NULL, NULL, 0, NULL},
};

static struct PyModuleDef module_def = {
    PyModuleDef_HEAD_INIT, "_frame_native",
    "The hot path's MAVLink framing in C (see dnacd/link/_frame_native.c).", -1, module_methods,
    NULL, NULL, NULL, NULL,
};

PyMODINIT_FUNC PyInit__frame_native(void) {
    make_crc_table();
    if (PyType_Ready(&ScannerType) < 0)
        return NULL;
    PyObject *m = PyModule_Create(&module_def);
    if (m == NULL)
        return NULL;
    Py_INCREF(&ScannerType);
    if (PyModule_AddObject(m, "Scanner", (PyObject *)&ScannerType) < 0) {
        Py_DECREF(&ScannerType);
        Py_DECREF(m);
        return NULL;
    }
    return m;
}
