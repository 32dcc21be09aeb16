/* The fused GRIP tick in C: measurement update, control law (with the gain-error scaling),
 * input map, safety chain (clamp, slew), equivalent input, time update.
 *
 * It computes what gripperd/gripstep.py generates in Python, line for line and in the same
 * order (the same literals, zero terms left out, sums from the left), with the time update as
 * the plain matrix product: against the generated step of a compensator built with
 * ``plain=True`` the two agree bit for bit, against the factorised one to rounding
 * (tests/test_gripcore.py).  The state stays in the compensator's Python lists (``s``, ``m``,
 * ``g``, ``counts``): read and written every call, so everything else that reads or switches
 * them (the force estimate, the gain stages, a fault's re-initialisation) sees no difference.
 *
 * Where the Python step raises (floor of an infinite map argument, theta = d / 0), this one
 * goes on with IEEE arithmetic: an infinite map argument gives the top of the table, clamped to
 * v_max by the safety chain; a NaN control deviation returns NaN as the Python step does.
 *
 * C11, -Wall -Wextra -Werror; the constants are copied in at construction, nothing is
 * allocated per call but the floats handed back to Python.
 */
#define PY_SSIZE_T_CLEAN
#include <Python.h>
#include <structmember.h>
#include <math.h>
#include <string.h>

#define MAX_STATES 64

enum { MAP_NONE = 0, MAP_QUADRATIC = 1, MAP_STATIC = 2 };

/* the input map's constants, in this order (gripstep.map_constants) */
enum { K_V0, K_V0SQ, K_INV_Q, K_Q, K_INV_U_STEP, K_U_STEP, K_V_LAST, K_LAST_V, K_INV_V_STEP,
       K_U_LAST, K_LAST_U, N_MAP_CONSTANTS };

typedef struct {
    PyObject_HEAD
    Py_ssize_t n;
    PyObject *s, *m, *g, *counts;  /* the compensator's lists (owned references) */
    double cy[MAX_STATES], cf[MAX_STATES], kc[MAX_STATES];
    double *ab;                    /* n rows of n + 1: A[i], B[i] */
    double lc;
    int gain_error;
    double th_lo, th_hi;
    int map_kind;
    double k[N_MAP_CONSTANTS];
    double *vt, *vd, *ut, *ud;     /* the map's tables and their steps (static map) */
    Py_ssize_t n_vt, n_ut;
    double v_max, slew;
} GripStep;

static double *copy_doubles(PyObject *bytes, Py_ssize_t want, const char *what) {
    if (!PyBytes_Check(bytes)) {
        PyErr_Format(PyExc_TypeError, "%s: bytes of float64 expected", what);
        return NULL;
    }
    Py_ssize_t len = PyBytes_GET_SIZE(bytes);
    if (len % (Py_ssize_t)sizeof(double) || (want >= 0 && len != want * (Py_ssize_t)sizeof(double))) {
        PyErr_Format(PyExc_ValueError, "%s: %zd bytes, not %zd float64", what, len, want);
        return NULL;
    }
    double *out = PyMem_Malloc(len ? (size_t)len : 1);
    if (out == NULL) {
        PyErr_NoMemory();
        return NULL;
    }
    memcpy(out, PyBytes_AS_STRING(bytes), (size_t)len);
    return out;
}

static int copy_fixed(double *dst, PyObject *bytes, Py_ssize_t n, const char *what) {
    double *tmp = copy_doubles(bytes, n, what);
    if (tmp == NULL)
        return -1;
    memcpy(dst, tmp, (size_t)n * sizeof(double));
    PyMem_Free(tmp);
    return 0;
}

static int check_list(PyObject *o, Py_ssize_t min_len, const char *what) {
    if (!PyList_CheckExact(o) || PyList_GET_SIZE(o) < min_len) {
        PyErr_Format(PyExc_TypeError, "%s: a list of at least %zd items expected", what, min_len);
        return -1;
    }
    return 0;
}

static void GripStep_dealloc(GripStep *self) {
    Py_XDECREF(self->s);
    Py_XDECREF(self->m);
    Py_XDECREF(self->g);
    Py_XDECREF(self->counts);
    PyMem_Free(self->ab);
    PyMem_Free(self->vt);
    PyMem_Free(self->vd);
    PyMem_Free(self->ut);
    PyMem_Free(self->ud);
    Py_TYPE(self)->tp_free((PyObject *)self);
}

static int GripStep_init(GripStep *self, PyObject *args, PyObject *kwds) {
    static char *kwlist[] = {"s", "m", "g", "counts", "cy", "cf", "kc", "ab", "lc",
                             "gain_error", "th_lo", "th_hi", "map_kind", "map_constants",
                             "vt", "vd", "ut", "ud", "v_max", "slew", NULL};
    PyObject *s, *m, *g, *counts, *cy, *cf, *kc, *ab, *mk, *vt, *vd, *ut, *ud;
    double lc, th_lo, th_hi, v_max, slew;
    int gain_error, map_kind;
    if (!PyArg_ParseTupleAndKeywords(args, kwds, "OOOOSSSSdpddiSSSSSdd", kwlist, &s, &m, &g,
                                     &counts, &cy, &cf, &kc, &ab, &lc, &gain_error, &th_lo,
                                     &th_hi, &map_kind, &mk, &vt, &vd, &ut, &ud, &v_max, &slew))
        return -1;
    Py_ssize_t n = PyBytes_GET_SIZE(cy) / (Py_ssize_t)sizeof(double);
    if (n < 1 || n > MAX_STATES) {
        PyErr_Format(PyExc_ValueError, "%zd states: 1 to %d supported", n, MAX_STATES);
        return -1;
    }
    if (check_list(s, n + 1, "s") || check_list(m, n, "m") || check_list(g, 4, "g")
        || check_list(counts, 2, "counts"))
        return -1;
    if (map_kind != MAP_NONE && map_kind != MAP_QUADRATIC && map_kind != MAP_STATIC) {
        PyErr_Format(PyExc_ValueError, "map_kind %d: 0 (none), 1 (quadratic), 2 (static)",
                     map_kind);
        return -1;
    }
    self->n = n;
    if (copy_fixed(self->cy, cy, n, "cy") || copy_fixed(self->cf, cf, n, "cf")
        || copy_fixed(self->kc, kc, n, "kc") || copy_fixed(self->k, mk, N_MAP_CONSTANTS,
                                                           "map_constants"))
        return -1;
    PyMem_Free(self->ab);
    PyMem_Free(self->vt);
    PyMem_Free(self->vd);
    PyMem_Free(self->ut);
    PyMem_Free(self->ud);
    self->ab = self->vt = self->vd = self->ut = self->ud = NULL;
    if ((self->ab = copy_doubles(ab, n * (n + 1), "ab")) == NULL
        || (self->vt = copy_doubles(vt, -1, "vt")) == NULL
        || (self->vd = copy_doubles(vd, -1, "vd")) == NULL
        || (self->ut = copy_doubles(ut, -1, "ut")) == NULL
        || (self->ud = copy_doubles(ud, -1, "ud")) == NULL)
        return -1;
    self->n_vt = PyBytes_GET_SIZE(vt) / (Py_ssize_t)sizeof(double);
    self->n_ut = PyBytes_GET_SIZE(ut) / (Py_ssize_t)sizeof(double);
    if (map_kind == MAP_STATIC) {
        /* the tables' last indices, as the generated step compares them */
        double last_v = self->k[K_LAST_V], last_u = self->k[K_LAST_U];
        if (!(last_v >= 0 && last_v == floor(last_v) && (Py_ssize_t)last_v == self->n_vt - 1
              && PyBytes_GET_SIZE(vd) / (Py_ssize_t)sizeof(double) >= (Py_ssize_t)last_v
              && last_u >= 0 && last_u == floor(last_u) && (Py_ssize_t)last_u == self->n_ut - 1
              && PyBytes_GET_SIZE(ud) / (Py_ssize_t)sizeof(double) >= (Py_ssize_t)last_u)) {
            PyErr_SetString(PyExc_ValueError, "the static map's tables and their last indices "
                                              "do not match");
            return -1;
        }
    }
    self->lc = lc;
    self->gain_error = gain_error;
    self->th_lo = th_lo;
    self->th_hi = th_hi;
    self->map_kind = map_kind;
    self->v_max = v_max;
    self->slew = slew;
    Py_INCREF(s);
    Py_XSETREF(self->s, s);
    Py_INCREF(m);
    Py_XSETREF(self->m, m);
    Py_INCREF(g);
    Py_XSETREF(self->g, g);
    Py_INCREF(counts);
    Py_XSETREF(self->counts, counts);
    return 0;
}

/* a list item as a double (-1 and an exception when it is not a number) */
static inline double item(PyObject *list, Py_ssize_t i) {
    PyObject *o = PyList_GET_ITEM(list, i);
    return PyFloat_CheckExact(o) ? PyFloat_AS_DOUBLE(o) : PyFloat_AsDouble(o);
}

/* list[i] = o (a new reference, or NULL: -1, the error set) */
static inline int replace_item(PyObject *list, Py_ssize_t i, PyObject *o) {
    if (o == NULL)
        return -1;
    PyObject *old = PyList_GET_ITEM(list, i);
    PyList_SET_ITEM(list, i, o);
    Py_DECREF(old);
    return 0;
}

static inline int set_item(PyObject *list, Py_ssize_t i, double v) {
    return replace_item(list, i, PyFloat_FromDouble(v));
}

static inline int bump(PyObject *list, Py_ssize_t i) {
    long long c = PyLong_AsLongLong(PyList_GET_ITEM(list, i));
    if (c == -1 && PyErr_Occurred())
        return -1;
    return replace_item(list, i, PyLong_FromLongLong(c + 1));
}

/* sum of c[j] x[j] over the nonzero c[j], from the left, as tickcode.dot writes it */
static inline double dot(const double *c, const double *x, Py_ssize_t n) {
    double acc = 0.0;
    int first = 1;
    for (Py_ssize_t j = 0; j < n; j++) {
        if (c[j] != 0.0) {
            double t = c[j] * x[j];
            acc = first ? t : acc + t;
            first = 0;
        }
    }
    return acc;
}

static inline double arg(PyObject *o) {
    return PyFloat_CheckExact(o) ? PyFloat_AS_DOUBLE(o) : PyFloat_AsDouble(o);
}

static PyObject *GripStep_step(GripStep *self, PyObject *const *args, Py_ssize_t nargs) {
    if (nargs != 3) {
        PyErr_Format(PyExc_TypeError, "step(y, r, v_prev): 3 arguments, %zd given", nargs);
        return NULL;
    }
    double y = arg(args[0]), r = arg(args[1]), v_prev = arg(args[2]);
    if (PyErr_Occurred()) /* a non-number, before anything else is read */
        return NULL;
    const Py_ssize_t n = self->n;
    PyObject *s = self->s, *m = self->m, *g = self->g, *counts = self->counts;
    if (PyList_GET_SIZE(s) < n + 1 || PyList_GET_SIZE(m) < n || PyList_GET_SIZE(g) < 4
        || PyList_GET_SIZE(counts) < 2) {
        PyErr_SetString(PyExc_ValueError, "the compensator's lists were shortened");
        return NULL;
    }
    double x[MAX_STATES + 1], mi[MAX_STATES];
    for (Py_ssize_t i = 0; i < n; i++) {
        if ((x[i] = item(s, i)) == -1.0 && PyErr_Occurred())
            return NULL;
        if ((mi[i] = item(m, i)) == -1.0 && PyErr_Occurred())
            return NULL;
    }
    double up = 0.0, g3 = 0.0;
    if (self->gain_error) {
        up = item(g, 0);
        if (up == -1.0 && PyErr_Occurred())
            return NULL;
        g3 = item(g, 3);
        if (g3 == -1.0 && PyErr_Occurred())
            return NULL;
    }
    /* measurement update */
    double e = y - dot(self->cy, x, n);
    for (Py_ssize_t i = 0; i < n; i++)
        x[i] = x[i] + mi[i] * e;
    double f = dot(self->cf, x, n);
    if (set_item(s, n, f))
        return NULL;
    double u = -(dot(self->kc, x, n)) + self->lc * r;
    int sc = 0;
    double th = 0.0;
    const Py_ssize_t xd = n - 1;
    if (self->gain_error) {
        sc = up >= g3 || up <= -g3;
        if (sc) {
            th = x[xd] / up;
            if (th > self->th_hi)
                th = self->th_hi;
            else if (th < self->th_lo)
                th = self->th_lo;
            u = (u + x[xd]) / (1.0 + th);
        }
    }
    if (u != u) { /* the posterior, as the composition leaves it */
        for (Py_ssize_t i = 0; i < n; i++)
            if (set_item(s, i, x[i]))
                return NULL;
        return PyFloat_FromDouble(u);
    }
    const double *k = self->k;
    double v;
    /* input map: u -> v */
    if (self->map_kind == MAP_NONE) {
        v = k[K_V0] + u;
    } else if (self->map_kind == MAP_STATIC && u >= 0.0) {
        double q = u * k[K_INV_U_STEP];
        if (q >= k[K_LAST_V]) {
            v = k[K_V_LAST] + (q - k[K_LAST_V]) * k[K_U_STEP];
        } else {
            Py_ssize_t i = (Py_ssize_t)q; /* q >= 0: truncation is floor */
            v = self->vt[i] + (q - (double)i) * self->vd[i];
        }
    } else {
        double r2 = k[K_V0SQ] + k[K_INV_Q] * u;
        v = r2 > 0.0 ? sqrt(r2) : 0.0;
    }
    /* safety chain: clamp, slew (SafetyChain.apply's order and counters) */
    if (v > self->v_max) {
        v = self->v_max;
        if (bump(counts, 0))
            return NULL;
    } else if (v < 0.0) {
        v = 0.0;
        if (bump(counts, 0))
            return NULL;
    }
    if (v > v_prev + self->slew) {
        v = v_prev + self->slew;
        if (bump(counts, 1))
            return NULL;
    } else if (v < v_prev - self->slew) {
        v = v_prev - self->slew;
        if (bump(counts, 1))
            return NULL;
    }
    /* equivalent input of the voltage applied */
    double ue;
    if (self->map_kind == MAP_NONE) {
        ue = v - k[K_V0];
    } else if (self->map_kind == MAP_STATIC && v >= k[K_V0]) {
        double q = (v - k[K_V0]) * k[K_INV_V_STEP];
        if (q >= k[K_LAST_U]) {
            ue = k[K_U_LAST];
        } else {
            Py_ssize_t i = (Py_ssize_t)q;
            ue = self->ut[i] + (q - (double)i) * self->ud[i];
        }
    } else {
        ue = (v * v - k[K_V0SQ]) * k[K_Q];
    }
    if (self->gain_error) {
        if (sc)
            x[xd] = th * ue;
        if (set_item(g, 0, ue))
            return NULL;
    }
    /* time update, the plain product: x- = A x + B ue */
    x[n] = ue;
    for (Py_ssize_t i = 0; i < n; i++)
        if (set_item(s, i, dot(self->ab + i * (n + 1), x, n + 1)))
            return NULL;
    return PyFloat_FromDouble(v);
}

static PyMethodDef GripStep_methods[] = {
    {"step", (PyCFunction)(void (*)(void))GripStep_step, METH_FASTCALL,
     "step(y, r, v_prev) -> v: one GRIP tick (gripperd.gripstep)."},
    {NULL, NULL, 0, NULL},
};

static PyMemberDef GripStep_members[] = {
    {"s", T_OBJECT_EX, offsetof(GripStep, s), READONLY, "the compensator's state list"},
    {"m", T_OBJECT_EX, offsetof(GripStep, m), READONLY, "its gain list"},
    {"g", T_OBJECT_EX, offsetof(GripStep, g), READONLY, "its gain-error list"},
    {"counts", T_OBJECT_EX, offsetof(GripStep, counts), READONLY, "[clamped, slewed]"},
    {NULL, 0, 0, 0, NULL},
};

static PyTypeObject GripStepType = {
    PyVarObject_HEAD_INIT(NULL, 0)
    .tp_name = "gripperd._gripcore.GripStep",
    .tp_basicsize = sizeof(GripStep),
    .tp_dealloc = (destructor)GripStep_dealloc,
    .tp_flags = Py_TPFLAGS_DEFAULT,
    .tp_doc = "The fused GRIP tick over a compensator's lists (gripperd.gripstep).",
    .tp_methods = GripStep_methods,
    .tp_members = GripStep_members,
    .tp_init = (initproc)GripStep_init,
    .tp_new = PyType_GenericNew,
};

static struct PyModuleDef gripcore_module = {
    PyModuleDef_HEAD_INIT, "_gripcore", "The fused GRIP tick in C (gripperd.gripstep).", -1,
    NULL, NULL, NULL, NULL, NULL,
};

PyMODINIT_FUNC PyInit__gripcore(void) {
    if (PyType_Ready(&GripStepType) < 0)
        return NULL;
    PyObject *mod = PyModule_Create(&gripcore_module);
    if (mod == NULL)
        return NULL;
    Py_INCREF(&GripStepType);
    if (PyModule_AddObject(mod, "GripStep", (PyObject *)&GripStepType) < 0
        || PyModule_AddIntConstant(mod, "MAX_STATES", MAX_STATES) < 0
        || PyModule_AddIntConstant(mod, "N_MAP_CONSTANTS", N_MAP_CONSTANTS) < 0) {
        Py_DECREF(&GripStepType);
        Py_DECREF(mod);
        return NULL;
    }
    return mod;
}
