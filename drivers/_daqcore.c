/* The DAQ driver's per-sample and per-frame path in C: gripperd.drivers._daqcore.
 *
 * ``Core`` is the base class of ``SerialDaq`` (drivers/daq.py) when this extension is built, and
 * ``AmpCore`` that of ``AnalogHVAmp`` (drivers/hvamp.py); the pure-Python ``PyCore`` and
 * ``PyAmpCore`` (drivers/daq_core.py) are the same code line for line, the reference
 * the tests hold this one to (tests/test_daq_core.py: the same exchanges through both, every
 * tick's index, reading, lateness and every byte written compared).  What is here is what runs
 * every tick or every frame of the stream: the next sample, its reading and lateness, the
 * output queue, a DATA frame's bookkeeping and the OUTPUT frame's encoding (header, CRC and
 * COBS by the firmware's own codec, firmware/src/proto.c: one implementation on both ends of
 * the link).  Everything else of the driver (handshake, commands, faults, reconnects, the
 * refill's control flow) stays Python and calls in here, or is called from here for what is
 * rare (``_next_frame`` when a frame is used up, ``_device_state`` when the device's state
 * changes).  Counters are the driver's ``DaqStats`` attributes, incremented through the object
 * (only on the paths where they change), except the per-block ones, kept here until ``stats``
 * is read.  The refill's steady state (``_refill_steady``) makes no Python object: the DATA
 * frames of its read are kept here (``CFrame``), and pyserial's POSIX port is read and written
 * through its file descriptor with the system calls pyserial makes (``_port_fd``, set by the
 * driver: drivers/daq.py ``_port_fd_of``).
 *
 * The state the Python side reads and writes is in members under the Python names (``_j``,
 * ``_f0``, ``cur_id``, ``vout``, ...): Python code and this code share one copy.
 */
#define PY_SSIZE_T_CLEAN
#include <Python.h>
#include <structmember.h>
#include <string.h>
#include <errno.h>
#include <poll.h>
#include <sys/ioctl.h>
#include <time.h>
#include <unistd.h>

#include "daqfw/proto.h"

#define OUT_AT DAQ_HEADER_SIZE           /* where an OUTPUT frame's codes start in _obuf */
#define MAX_OUTPUTS_PER_FRAME 200        /* drivers/daq.py MAX_OUTPUTS_PER_FRAME */
#define DATA_MIN (24 + DAQ_CRC_SIZE)     /* a raw DATA frame without samples */
#define DRIFT_ALLOWANCE 1e-3             /* drivers/daq.py DRIFT_ALLOWANCE */
#define PORT_READ_MAX 4096               /* the most one read of the port's descriptor takes */
#define CF_MAX 8                         /* the DATA frames of one read the steady refill keeps */

/* A DATA frame kept in C: its first sample index, samples, channels and codes (the frame's
 * int16 payload, len bytes). */
typedef struct {
    long long first, n, ch;
    Py_ssize_t len;
    uint8_t codes[DAQ_MAX_PAYLOAD];
} CFrame;

typedef struct {
    PyObject_HEAD
    /* the current frame and sample (drivers/daq.py _reset_stream) */
    long long j, fn, f0, fi, ch, cur_id, last, q_first, q_n;
    double vout, lo0, lsb0, ref, period_s, blate, t_read;
    PyObject *codes, *frames, *k_off, *now, *obuf, *q_runs, *in_frames;
    PyObject *t_ref; /* None or a float, as in Python */
    long long rx_seq, expect_idx; /* _rx_seq, _expect_idx: valid when has_rx_seq, has_expect */
    long long tx_seq;
    /* the per-block counters, kept here and added to the driver's stats (and the decoder's
     * frames) when the stats are read: an int object per block is an allocation */
    long long pend_reads, pend_writes, pend_output_frames, pend_outputs_sent, pend_frames;
    long long device_flags, delay_samples;
    long long steady_refills; /* refills done by _refill_steady */
    char armed, arm_confirmed, measuring, skip_backlog, progress_pending, connected; /* bools */
    char has_rx_seq, has_expect;
    /* the current frame's codes: cp (clen bytes) points into codes (a bytes object) or into a
     * frame the steady refill kept here: cf[side], cf_n[side] of them (the frames of a read, no
     * object; two sides: cf[cnext] the read's, cf[1 - cnext] the ones in use, so that a read
     * never overwrites a frame still in use) */
    const uint8_t *cp;
    Py_ssize_t clen;
    char cframe;  /* the last refill's frames are the ones kept here (cf[1 - cnext]) */
    char direct;  /* on_data: a frame goes to cf[cnext], not to _in_frames */
    int cnext, cf_n[2];
    CFrame cf[2][CF_MAX];
    /* the port's file descriptor when it is pyserial's own POSIX port (drivers/daq.py
     * _port_fd_of; -1: every read and write through the port object), its timeouts (s; < 0:
     * none), and the steady refill's read buffer */
    int port_fd;
    double port_timeout_s, port_write_timeout_s;
    uint8_t rbuf[PORT_READ_MAX];
} Core;

static PyObject *ProtocolError; /* gripperd.drivers.daq_protocol.ProtocolError */
static PyObject *SerialException, *SerialTimeoutException; /* pyserial's */
static PyObject *s_fatal, *s_fault, *s_pending, *s_output_frames, *s_outputs_sent,
    *s_feed, *s_await_frames, *s_use_frames, *s_malformed, *s_ser, *s_write_port, *s_read_port,
    *s_in_waiting, *s_last_tx, *s_writes, *s_reads, *s_max_backlog, *s_next_k, *s_flush;
static PyObject *s_refill, *s_scale, *s_decoder, *s_buf, *s_discarding, *s_frames, *s_stats, *s_echoes, *s_seq_gaps,
    *s_lost_samples, *s_lost_spans, *s_out_of_order, *s_late_arrival_frames,
    *s_saturated_samples, *s_late_output_frames, *s_clamped_output_frames,
    *s_tx_overrun_frames, *s_delay_mismatch_frames, *s_raw_stats;

/* ------------------------------------------------------------------ helpers */
static int add_count(PyObject *obj, PyObject *name, long long by) {
    PyObject *v = PyObject_GetAttr(obj, name);
    if (v == NULL) return -1;
    long long x = PyLong_AsLongLong(v);
    Py_DECREF(v);
    if (x == -1 && PyErr_Occurred()) return -1;
    PyObject *n = PyLong_FromLongLong(x + by);
    if (n == NULL) return -1;
    int r = PyObject_SetAttr(obj, name, n);
    Py_DECREF(n);
    return r;
}

static int attr_true(PyObject *obj, PyObject *name) {
    PyObject *v = PyObject_GetAttr(obj, name);
    if (v == NULL) return -1;
    int r = PyObject_IsTrue(v);
    Py_DECREF(v);
    return r;
}

static void set_obj(PyObject **slot, PyObject *v) { Py_XSETREF(*slot, v); }

/* Serial-number unwrap of a 32-bit index next to ref: ref + ((idx - ref + 2^31) mod 2^32) - 2^31,
 * Python's floor modulo. */
static long long unwrap(long long idx, long long ref) {
    long long d = (idx - ref + (1LL << 31)) % (1LL << 32);
    if (d < 0) d += 1LL << 32;
    return ref + d - (1LL << 31);
}

/* The code of channel c of the current frame's sample j (its codes: the DATA frame's int16
 * payload as bytes, channels interleaved), or -1 with an exception. */
static int code_at(Core *self, long long j, long long c, long *code) {
    long long at = 2 * (j * self->ch + c);
    if (self->cp == NULL || j < 0 || at < 0 || at + 2 > self->clen) {
        PyErr_SetString(PyExc_IndexError, "DAQ core: the current frame holds no such sample");
        return -1;
    }
    *code = daq_get_i16(self->cp + at);
    return 0;
}

/* The current frame's codes: a bytes object (held), or none (anything else: no sample). */
static void use_codes(Core *self, PyObject *codes) {
    Py_XSETREF(self->codes, Py_NewRef(codes));
    if (PyBytes_Check(codes)) {
        self->cp = (const uint8_t *)PyBytes_AS_STRING(codes);
        self->clen = PyBytes_GET_SIZE(codes);
    } else {
        self->cp = NULL;
        self->clen = 0;
    }
}

/* ------------------------------------------------------------------ the clock's side */
static int as_ll(PyObject *v, long long *out) {
    *out = PyLong_AsLongLong(v);
    return (*out == -1 && PyErr_Occurred()) ? -1 : 0;
}

/* The next frame of the last refill, or a refill (_refill: blocking for the next block). */
static Py_ssize_t frame_count(Core *self) {
    if (self->cframe) return self->cf_n[1 - self->cnext];
    return self->frames != NULL && PyList_Check(self->frames) ? PyList_GET_SIZE(self->frames) : 0;
}

static int next_frame(Core *self) {
    long long fi = self->fi + 1;
    if (fi >= frame_count(self)) {
        PyObject *r = PyObject_CallMethodNoArgs((PyObject *)self, s_refill);
        if (r == NULL) return -1;
        Py_DECREF(r);
        fi = 0;
    }
    if (self->cframe && fi < frame_count(self)) { /* a frame the steady refill kept here */
        const CFrame *f = &self->cf[1 - self->cnext][fi];
        self->fi = fi;
        self->f0 = f->first;
        self->fn = f->n;
        self->ch = f->ch;
        self->cp = f->codes;
        self->clen = f->len;
        self->blate = (double)(self->last - self->f0 - self->fn + 1) * self->period_s;
        return 0;
    }
    if (self->cframe || fi >= frame_count(self)) {
        PyErr_SetString(PyExc_RuntimeError, "DAQ core: the refill gave no frame");
        return -1;
    }
    PyObject *b = PyList_GET_ITEM(self->frames, fi);
    if (!PyTuple_CheckExact(b) || PyTuple_GET_SIZE(b) != 5) {
        PyErr_SetString(PyExc_RuntimeError, "DAQ core: a frame is not (first, n, ch, codes, _)");
        return -1;
    }
    Py_INCREF(b); /* held while its ints are read: nothing may pull it from under us */
    long long f0, fn, ch;
    if (as_ll(PyTuple_GET_ITEM(b, 0), &f0) < 0 || as_ll(PyTuple_GET_ITEM(b, 1), &fn) < 0 ||
        as_ll(PyTuple_GET_ITEM(b, 2), &ch) < 0) {
        Py_DECREF(b);
        return -1;
    }
    self->fi = fi;
    self->f0 = f0;
    self->fn = fn;
    self->ch = ch;
    use_codes(self, PyTuple_GET_ITEM(b, 3));
    Py_DECREF(b);
    self->blate = (double)(self->last - f0 - fn + 1) * self->period_s;
    return 0;
}

static PyObject *Core_next_sample(Core *self, PyObject *Py_UNUSED(ignored)) {
    long long j = self->j + 1;
    if (j >= self->fn) {
        if (next_frame(self) < 0) return NULL;
        j = 0;
    }
    long code;
    if (code_at(self, j, 0, &code) < 0) return NULL;
    self->j = j;
    long long cur = self->f0 + j;
    self->cur_id = cur;
    self->vout = self->lo0 + (double)(code + 32768) * self->lsb0;
    long long off = PyLong_AsLongLong(self->k_off);
    if (off == -1 && PyErr_Occurred()) return NULL;
    return PyLong_FromLongLong(cur + off);
}

static PyObject *Core_lateness_s(Core *self, PyObject *Py_UNUSED(ignored)) {
    if (self->now == NULL) {
        PyErr_SetString(PyExc_RuntimeError, "DAQ core: no clock");
        return NULL;
    }
    PyObject *t = PyObject_CallNoArgs(self->now);
    if (t == NULL) return NULL;
    double now = PyFloat_AsDouble(t);
    Py_DECREF(t);
    if (now == -1.0 && PyErr_Occurred()) return NULL;
    double late = now - (self->ref + (double)(self->f0 + self->fn + self->j) * self->period_s);
    return PyFloat_FromDouble(late > 0.0 ? late : 0.0);
}

static PyObject *Core_backlog_s(Core *self, PyObject *Py_UNUSED(ignored)) {
    return PyFloat_FromDouble(self->blate);
}

static PyObject *Core_read_vout(Core *self, PyObject *Py_UNUSED(ignored)) {
    return PyFloat_FromDouble(self->vout);
}

/* monitor_V(): channel 1 of the current sample, volts at the ADC (nan without one). */
static PyObject *Core_monitor_V(Core *self, PyObject *Py_UNUSED(ignored)) {
    if (self->ch < 2 || self->cp == NULL || self->clen == 0) return PyFloat_FromDouble(Py_NAN);
    PyObject *scale = PyObject_GetAttr((PyObject *)self, s_scale);
    if (scale == NULL) return NULL;
    PyObject *result = NULL;
    if (!PyList_Check(scale) || PyList_GET_SIZE(scale) < 2) {
        result = PyFloat_FromDouble(Py_NAN);
    } else {
        PyObject *pair = PyList_GET_ITEM(scale, 1);
        double lo1, lsb1;
        long code;
        if (PyTuple_Check(pair) && PyTuple_GET_SIZE(pair) == 2 &&
            !((lo1 = PyFloat_AsDouble(PyTuple_GET_ITEM(pair, 0))) == -1.0 && PyErr_Occurred()) &&
            !((lsb1 = PyFloat_AsDouble(PyTuple_GET_ITEM(pair, 1))) == -1.0 && PyErr_Occurred()) &&
            code_at(self, self->j, 1, &code) == 0)
            result = PyFloat_FromDouble(lo1 + (double)(code + 32768) * lsb1);
        else if (!PyErr_Occurred())
            PyErr_SetString(PyExc_TypeError, "DAQ core: _scale[1] is not (lo, lsb)");
    }
    Py_DECREF(scale);
    return result;
}

/* ------------------------------------------------------------------ outputs */
static void put_code(Core *self, long long at, int16_t code) {
    daq_put_i16((uint8_t *)PyByteArray_AS_STRING(self->obuf) + at, code);
}

/* The code (an int16 already checked) for the current sample: a run of consecutive tags grows,
 * a second write in a tick replaces its code, anything else closes the run (_q_runs). */
static int queue_code(Core *self, long c) {
    if (self->obuf == NULL || !PyByteArray_Check(self->obuf) ||
        PyByteArray_GET_SIZE(self->obuf) < (Py_ssize_t)DAQ_MAX_FRAME) {
        PyErr_SetString(PyExc_RuntimeError, "DAQ core: no output buffer");
        return -1;
    }
    long long tag = self->cur_id, n = self->q_n;
    if (n) {
        long long nxt = self->q_first + n;
        if (tag == nxt) {
            if (n < MAX_OUTPUTS_PER_FRAME) {
                put_code(self, OUT_AT + 2 * n, (int16_t)c);
                self->q_n = n + 1;
                return 0;
            }
        } else if (tag == nxt - 1) {
            put_code(self, OUT_AT + 2 * n - 2, (int16_t)c);
            return 0;
        }
        const char *b = PyByteArray_AS_STRING(self->obuf);
        PyObject *run = Py_BuildValue("(LLy#)", self->q_first, n, b + OUT_AT,
                                      (Py_ssize_t)(2 * n));
        if (run == NULL) return -1;
        int r = self->q_runs != NULL && PyList_Check(self->q_runs) ?
                PyList_Append(self->q_runs, run) : -1;
        Py_DECREF(run);
        if (r < 0) {
            if (!PyErr_Occurred()) PyErr_SetString(PyExc_RuntimeError, "DAQ core: no run list");
            return -1;
        }
    }
    put_code(self, OUT_AT, (int16_t)c);
    self->q_first = tag;
    self->q_n = 1;
    return 0;
}

static PyObject *Core_queue_output(Core *self, PyObject *code) {
    long c = PyLong_CheckExact(code) ? PyLong_AsLong(code) : DAQ_CODE_MAX + 1L;
    if (c == -1 && PyErr_Occurred()) { /* beyond a C long: out of range */
        PyErr_Clear();
        c = DAQ_CODE_MAX + 1L;
    }
    if (c < DAQ_CODE_MIN || c > DAQ_CODE_MAX) {
        PyObject *r = PyObject_Repr(code);
        if (r != NULL)
            PyErr_Format(PyExc_ValueError, "DAC code %U is not an int in %d..%d", r,
                         DAQ_CODE_MIN, DAQ_CODE_MAX);
        Py_XDECREF(r);
        return NULL;
    }
    if (queue_code(self, c) < 0) return NULL;
    Py_RETURN_NONE;
}

/* _output_frame(seq, first, n): the wire bytes of the OUTPUT frame tagged first whose n codes
 * are in _obuf (header and CRC written around them, COBS, the delimiter). */
static Py_ssize_t encode_output(Core *self, long long seq, long long first, long long n,
                                uint8_t out[DAQ_MAX_ENCODED + 1]) {
    if (n < 0 || n > MAX_OUTPUTS_PER_FRAME || self->obuf == NULL || !PyByteArray_Check(self->obuf) ||
        PyByteArray_GET_SIZE(self->obuf) < (Py_ssize_t)DAQ_MAX_FRAME) {
        PyErr_SetString(PyExc_ValueError, "DAQ core: bad OUTPUT frame");
        return -1;
    }
    uint8_t *raw = (uint8_t *)PyByteArray_AS_STRING(self->obuf);
    size_t len = daq_frame_raw(DAQ_T_OUTPUT, (uint16_t)(seq & 0xFFFF),
                               (uint32_t)(first & 0xFFFFFFFFLL), (uint16_t)n, 0, raw + OUT_AT,
                               (size_t)(2 * n), raw);
    return (Py_ssize_t)daq_frame_wrap(raw, len, out);
}

static PyObject *output_frame(Core *self, long long seq, long long first, long long n) {
    uint8_t out[DAQ_MAX_ENCODED + 1];
    Py_ssize_t k = encode_output(self, seq, first, n, out);
    return k < 0 ? NULL : PyBytes_FromStringAndSize((const char *)out, k);
}

static PyObject *Core_output_frame(Core *self, PyObject *const *args, Py_ssize_t nargs) {
    if (nargs != 3) {
        PyErr_SetString(PyExc_TypeError, "_output_frame(seq, first, n)");
        return NULL;
    }
    long long seq = PyLong_AsLongLong(args[0]), first = PyLong_AsLongLong(args[1]);
    long long n = PyLong_AsLongLong(args[2]);
    if (PyErr_Occurred()) return NULL;
    return output_frame(self, seq, first, n);
}

/* ------------------------------------------------------------------ a DATA frame */
static int note_flag(PyObject *st, long flags, long bit, PyObject *name) {
    return (flags & bit) ? add_count(st, name, 1) : 0;
}

static PyObject *cframe_list(Core *self, int in_use);

/* The frames of the read kept in C so far appended to _in_frames; the rest of the read goes
 * there too (direct off). */
static int spill_cframes(Core *self) {
    PyObject *l = cframe_list(self, 0);
    int bad = l == NULL || self->in_frames == NULL || !PyList_Check(self->in_frames) ||
              PyList_SetSlice(self->in_frames, PY_SSIZE_T_MAX, PY_SSIZE_T_MAX, l) < 0;
    Py_XDECREF(l);
    if (bad) {
        if (!PyErr_Occurred()) PyErr_SetString(PyExc_RuntimeError, "DAQ core: no frame list");
        return -1;
    }
    self->cf_n[self->cnext] = 0;
    self->direct = 0;
    return 0;
}

/* _on_data(raw): a checked raw DATA frame (Decoder.feed_raw): the device state, the sample
 * index's continuity, the frame queued as (first, n, channels, codes, None) with its codes as
 * the frame's int16 payload (bytes: no object per sample; PyCore keeps tuples), the
 * arrival reference, the frame's flags and echo.  drivers/daq_core.py PyCore._on_data is the
 * same, line for line. */
static PyObject *on_data(Core *self, const uint8_t *p, Py_ssize_t size) {
    PyObject *me = (PyObject *)self;
    long long seq = daq_get_u16(p + 2), idx = daq_get_u32(p + 4), n = daq_get_u16(p + 8);
    long flags = daq_get_u16(p + 10);
    long long ch = p[12], tag = daq_get_u32(p + 14), applied = daq_get_u32(p + 18);
    PyObject *st = PyObject_GetAttr(me, s_raw_stats);
    if (st == NULL) return NULL;
    PyObject *result = NULL;
    /* the device state, as _device_state (inlined: this runs once per block); a change of
     * the arming state goes to _device_state itself */
    {
        if ((self->armed && (flags & DAQ_F_WATCHDOG_TRIPPED)) ||
            (self->arm_confirmed && !(flags & DAQ_F_ARMED))) {
            /* Python runs here: the frames of this read kept in C so far go to the list
             * first, and the rest of the read too, where the decoder's path has them */
            if (self->direct && spill_cframes(self) < 0) goto done;
            PyObject *r = PyObject_CallMethod(me, "_device_state", "Ll", seq, flags);
            if (r == NULL) goto done;
            Py_DECREF(r);
        } else {
            if (self->has_rx_seq) {
                long long gap = (seq - self->rx_seq - 1) & 0xFFFF;
                if (gap && add_count(st, s_seq_gaps, gap) < 0) goto done;
            }
            self->rx_seq = seq;
            self->has_rx_seq = 1;
            self->device_flags = flags;
        }
    }
    long long k = n * ch;
    if (ch == 0 || size != (Py_ssize_t)(DATA_MIN + 2 * k)) {
        PyErr_Format(ProtocolError,
                     "DATA of %lld samples x %lld channels needs %lld payload bytes, got %lld",
                     n, ch, (long long)DAQ_DATA_HEAD_SIZE + 2 * k,
                     (long long)(size - DATA_MIN + DAQ_DATA_HEAD_SIZE));
        goto done;
    }
    long long first;
    if (!self->has_expect) {
        first = idx;
    } else {
        long long exp = self->expect_idx;
        first = unwrap(idx, exp);
        if (!self->skip_backlog) {
            if (first > exp) {
                if (add_count(st, s_lost_samples, first - exp) < 0) goto done;
                if (add_count(st, s_lost_spans, 1) < 0) goto done;
            } else if (first < exp) {
                if (add_count(st, s_out_of_order, 1) < 0) goto done;
                result = Py_NewRef(Py_None);
                goto done;
            }
        }
    }
    self->expect_idx = first + n;
    self->has_expect = 1;
    if (n == 0) {
        result = Py_NewRef(Py_None);
        goto done;
    }
    long long sat = 0;
    for (long long i = 0; i < n; i++) { /* channel 0 at the rails */
        int16_t c = daq_get_i16(p + 24 + 2 * i * ch);
        if (c == DAQ_CODE_MAX || c == DAQ_CODE_MIN) sat++;
    }
    if (self->direct && self->cf_n[self->cnext] < CF_MAX && 2 * k <= (long long)DAQ_MAX_PAYLOAD) {
        /* a frame of the steady refill's read: its codes copied here, no object */
        CFrame *f = &self->cf[self->cnext][self->cf_n[self->cnext]++];
        memcpy(f->codes, p + 24, (size_t)(2 * k));
        f->first = first;
        f->n = n;
        f->ch = ch;
        f->len = (Py_ssize_t)(2 * k);
    } else {
        /* the codes as the frame holds them: one bytes object, no object per sample */
        PyObject *codes = PyBytes_FromStringAndSize((const char *)p + 24, (Py_ssize_t)(2 * k));
        if (codes == NULL) goto done;
        PyObject *block = Py_BuildValue("(LLLNO)", first, n, ch, codes, Py_None);
        if (block == NULL) goto done;
        int app = self->in_frames != NULL && PyList_Check(self->in_frames) ?
                  PyList_Append(self->in_frames, block) : -1;
        Py_DECREF(block);
        if (app < 0) {
            if (!PyErr_Occurred()) PyErr_SetString(PyExc_RuntimeError, "DAQ core: no frame list");
            goto done;
        }
    }
    {
        double per = self->period_s;
        double obs = self->t_read - (double)(first + n) * per;
        double step = (double)n * per * DRIFT_ALLOWANCE;
        double ref = 0.0, next;
        int late = 0;
        if (self->t_ref != Py_None) {
            ref = PyFloat_AsDouble(self->t_ref);
            if (ref == -1.0 && PyErr_Occurred()) goto done;
        }
        if (self->t_ref == Py_None || obs < ref + step) {
            next = obs;
        } else {
            next = ref + step;
            late = obs - ref > (double)n * per;
        }
        PyObject *nref = PyFloat_FromDouble(next);
        if (nref == NULL) goto done;
        set_obj(&self->t_ref, nref);
        if (late && add_count(st, s_late_arrival_frames, 1) < 0) goto done;
    }
    if (sat && add_count(st, s_saturated_samples, sat) < 0) goto done;
    if (flags & (DAQ_F_OUTPUT_LATE | DAQ_F_OUTPUT_CLAMPED | DAQ_F_TX_OVERRUN)) {
        if (note_flag(st, flags, DAQ_F_OUTPUT_LATE, s_late_output_frames) < 0 ||
            note_flag(st, flags, DAQ_F_OUTPUT_CLAMPED, s_clamped_output_frames) < 0 ||
            note_flag(st, flags, DAQ_F_TX_OVERRUN, s_tx_overrun_frames) < 0)
            goto done;
    }
    if (flags & DAQ_F_ECHO_VALID) {
        long long t = unwrap(tag, first);
        long long d = unwrap(applied, first) - t;
        if (self->measuring) {
            PyObject *echoes = PyObject_GetAttr(me, s_echoes);
            if (echoes == NULL) goto done;
            PyObject *pair = Py_BuildValue("(LL)", t, d);
            int r = pair == NULL ? -1 : PyList_Append(echoes, pair);
            Py_XDECREF(pair);
            Py_DECREF(echoes);
            if (r < 0) goto done;
        } else {
            long long delay = self->delay_samples;
            if (delay >= 0 && d != delay && add_count(st, s_delay_mismatch_frames, 1) < 0)
                goto done;
        }
    }
    result = Py_NewRef(Py_None);
done:
    Py_DECREF(st);
    return result;
}

/* _take(data): a read that is exactly one whole, valid DATA frame (COBS, length, version, CRC)
 * while the decoder holds no partial frame is counted as the decoder's and handed to _on_data;
 * True.  Anything else is left to the decoder (False): its counters judge it. */
static PyObject *Core_on_data(Core *self, PyObject *raw_obj) {
    if (!PyBytes_Check(raw_obj) || PyBytes_GET_SIZE(raw_obj) < DATA_MIN) {
        PyErr_SetString(PyExc_TypeError, "_on_data needs a raw DATA frame (bytes)");
        return NULL;
    }
    return on_data(self, (const uint8_t *)PyBytes_AS_STRING(raw_obj), PyBytes_GET_SIZE(raw_obj));
}

/* One frame's wire bytes without the delimiter (n of them, no 0 among them) decoded into raw:
 * its raw length when it is a whole, valid DATA frame (COBS, length, version, CRC), else 0. */
static int32_t data_frame(const uint8_t *p, Py_ssize_t n, uint8_t raw[DAQ_MAX_ENCODED]) {
    if (n < 1 || (size_t)n > DAQ_MAX_ENCODED) return 0;
    memcpy(raw, p, (size_t)n);
    int32_t len = daq_cobs_decode_inplace(raw, (size_t)n);
    if (len < (int32_t)DATA_MIN || raw[0] != DAQ_PROTOCOL_VERSION || raw[1] != DAQ_T_DATA ||
        daq_crc16(raw, (size_t)len - DAQ_CRC_SIZE, 0xFFFF) != daq_get_u16(raw + len - DAQ_CRC_SIZE))
        return 0;
    return len;
}

/* 1 when the decoder holds no partial frame and is not discarding (a read may then be taken
 * past it), 0 when it does, -1 with an exception. */
static int decoder_idle(Core *self) {
    PyObject *dec = PyObject_GetAttr((PyObject *)self, s_decoder);
    if (dec == NULL) return -1;
    int result = -1;
    PyObject *buf = PyObject_GetAttr(dec, s_buf);
    if (buf != NULL) {
        int discarding = attr_true(dec, s_discarding);
        if (discarding >= 0)
            result = PyBytes_Check(buf) && PyBytes_GET_SIZE(buf) == 0 && !discarding;
    }
    Py_XDECREF(buf);
    Py_DECREF(dec);
    return result;
}

static int take(Core *self, const uint8_t *p, Py_ssize_t n) {
    if (n < 2 || p[n - 1] != 0 || memchr(p, 0, (size_t)(n - 1)) != NULL) return 0;
    uint8_t raw[DAQ_MAX_ENCODED];
    int32_t len = data_frame(p, n - 1, raw);
    if (len == 0) return 0;
    int idle = decoder_idle(self);
    if (idle <= 0) return idle;
    self->pend_frames++;
    PyObject *r = on_data(self, raw, len);
    if (r == NULL) return -1;
    Py_DECREF(r);
    return 1;
}

static PyObject *Core_take(Core *self, PyObject *data) {
    if (!PyBytes_Check(data)) Py_RETURN_FALSE;
    int r = take(self, (const uint8_t *)PyBytes_AS_STRING(data), PyBytes_GET_SIZE(data));
    return r < 0 ? NULL : PyBool_FromLong(r);
}

/* ------------------------------------------------------------------ the steady refill */
/* 1 when attribute ``name`` of ``obj`` is None, 0 when not, -1 with an exception. */
static int attr_none(PyObject *obj, PyObject *name) {
    PyObject *v = PyObject_GetAttr(obj, name);
    if (v == NULL) return -1;
    int r = v == Py_None;
    Py_DECREF(v);
    return r;
}

static int call_method1(PyObject *obj, PyObject *name, PyObject *arg) {
    PyObject *r = PyObject_CallMethodOneArg(obj, name, arg);
    if (r == NULL) return -1;
    Py_DECREF(r);
    return 0;
}

/* The port's exception in flight, through _port_error (the driver's error raised instead, or
 * the exception raised on); always -1. */
static int port_error(PyObject *me, int writing) {
    PyObject *type, *value, *tb;
    PyErr_Fetch(&type, &value, &tb);
    PyErr_NormalizeException(&type, &value, &tb);
    if (tb != NULL && value != NULL) PyException_SetTraceback(value, tb);
    PyObject *r = PyObject_CallMethod(me, "_port_error", "OO", value ? value : Py_None,
                                      writing ? Py_True : Py_False);
    if (r == NULL) { /* the driver's error, chained as Python's is */
        Py_XDECREF(type);
        Py_XDECREF(value);
        Py_XDECREF(tb);
        return -1;
    }
    Py_DECREF(r);
    PyErr_Restore(type, value, tb);
    return -1;
}

static int note_write(Core *self);
static int note_read(Core *self, Py_ssize_t got);

/* SerialDaq._write: the bytes to the port, the time of it, the count. */
static int link_write(Core *self, PyObject *ser, PyObject *data) {
    PyObject *me = (PyObject *)self;
    PyObject *r = PyObject_CallMethodOneArg(ser, s_write_port, data);
    if (r == NULL) return port_error(me, 1);
    Py_DECREF(r);
    return note_write(self);
}

static int in_waiting(PyObject *ser, Py_ssize_t *n) {
    PyObject *v = PyObject_GetAttr(ser, s_in_waiting);
    if (v == NULL) return -1;
    *n = PyLong_AsSsize_t(v);
    Py_DECREF(v);
    return (*n == -1 && PyErr_Occurred()) ? -1 : 0;
}

static PyObject *ser_read(PyObject *ser, Py_ssize_t n) {
    PyObject *k = PyLong_FromSsize_t(n);
    if (k == NULL) return NULL;
    PyObject *r = PyObject_CallMethodOneArg(ser, s_read_port, k);
    Py_DECREF(k);
    return r;
}

/* bytes ``b`` of a read (checked to fit) appended to rbuf at ``at``; the new length */
static Py_ssize_t rbuf_put(Core *self, Py_ssize_t at, PyObject *b) {
    Py_ssize_t n = PyBytes_GET_SIZE(b);
    memcpy(self->rbuf + at, PyBytes_AS_STRING(b), (size_t)n);
    return at + n;
}

/* SerialDaq._read(block=True) through the port object's methods: what the port holds, or the
 * first byte and what came with it, into rbuf (copied: no object made of the two); the count,
 * the time of it.  A read longer than rbuf is returned as the port's bytes in *big (rbuf
 * unused), for the decoder. */
static Py_ssize_t link_read(Core *self, PyObject *ser, PyObject **big) {
    PyObject *me = (PyObject *)self, *data = NULL, *more = NULL;
    Py_ssize_t n, got = -1;
    *big = NULL;
    if (in_waiting(ser, &n) < 0) goto port;
    if ((data = ser_read(ser, n ? n : 1)) == NULL) goto port;
    if (!n) {
        if (in_waiting(ser, &n) < 0) goto port;
        if (n && (more = ser_read(ser, n)) == NULL) goto port;
    }
    int bytes = PyBytes_Check(data) && (more == NULL || PyBytes_Check(more));
    Py_ssize_t total = bytes ? PyBytes_GET_SIZE(data) + (more ? PyBytes_GET_SIZE(more) : 0) : 0;
    if (!bytes || total > (Py_ssize_t)sizeof self->rbuf) { /* rare: the port's data, joined */
        *big = more == NULL ? Py_NewRef(data) : PyNumber_Add(data, more);
        if (*big == NULL) goto fail;
        int full = PyObject_IsTrue(*big);
        if (full < 0) {
            Py_CLEAR(*big);
            goto fail;
        }
        got = 0;
        total = full;
    } else {
        got = rbuf_put(self, 0, data);
        if (more != NULL) got = rbuf_put(self, got, more);
    }
    if (note_read(self, total) < 0) {
        Py_CLEAR(*big);
        got = -1;
    }
    goto fail; /* the port's objects released */
port:
    port_error(me, 0);
fail:
    Py_XDECREF(more);
    Py_XDECREF(data);
    return got;
}

/* _use_frames' steps before the frames are set: the largest backlog (first0 .. last: the frames'
 * first sample, the first frame's samples, the newest sample), the arrival reference, the
 * newest sample; 0, or -1 with an exception. */
static int span_begin(Core *self, long long first0, long long n0, long long last) {
    long long backlog = last - first0 - n0 + 1, cur;
    PyObject *st = PyObject_GetAttr((PyObject *)self, s_raw_stats);
    if (st == NULL) return -1;
    PyObject *mx = PyObject_GetAttr(st, s_max_backlog);
    int bad = mx == NULL || as_ll(mx, &cur) < 0;
    Py_XDECREF(mx);
    if (!bad && backlog > cur) {
        PyObject *v = PyLong_FromLongLong(backlog);
        bad = v == NULL || PyObject_SetAttr(st, s_max_backlog, v) < 0;
        Py_XDECREF(v);
    }
    Py_DECREF(st);
    if (bad) return -1;
    if (self->t_ref != NULL && self->t_ref != Py_None) {
        self->ref = PyFloat_AsDouble(self->t_ref);
    } else {
        PyObject *t = PyObject_CallNoArgs(self->now);
        if (t == NULL) return -1;
        self->ref = PyFloat_AsDouble(t);
        Py_DECREF(t);
    }
    if (self->ref == -1.0 && PyErr_Occurred()) return -1;
    self->last = last;
    return 0;
}

/* ... and after: the sample-index offset at the stream's first frame, the progress report. */
static int span_end(Core *self, long long first0) {
    PyObject *me = (PyObject *)self;
    if (self->k_off == NULL || self->k_off == Py_None) {
        PyObject *nk = PyObject_GetAttr(me, s_next_k);
        long long next_k;
        int bad = nk == NULL || as_ll(nk, &next_k) < 0;
        Py_XDECREF(nk);
        if (bad) return -1;
        PyObject *off = PyLong_FromLongLong(next_k - first0);
        if (off == NULL) return -1;
        Py_XSETREF(self->k_off, off);
    }
    if (self->progress_pending) {
        PyObject *r = PyObject_CallMethodNoArgs(me, s_flush);
        if (r == NULL) return -1;
        Py_DECREF(r);
    }
    return 0;
}

/* SerialDaq._use_frames without a backlog to skip: the frames read become the ones the next
 * samples come from. */
static int use_frames(Core *self) {
    PyObject *frames = self->in_frames;
    if (frames == NULL || !PyList_Check(frames) || PyList_GET_SIZE(frames) == 0) {
        PyErr_SetString(PyExc_RuntimeError, "DAQ core: the refill read no frame");
        return -1;
    }
    PyObject *fresh = PyList_New(0);
    if (fresh == NULL) return -1;
    self->in_frames = fresh; /* frames: ours now */
    Py_ssize_t nf = PyList_GET_SIZE(frames);
    long long first0, n0, firstl, nl;
    PyObject *b0 = PyList_GET_ITEM(frames, 0), *bl = PyList_GET_ITEM(frames, nf - 1);
    if (!PyTuple_Check(b0) || PyTuple_GET_SIZE(b0) < 2 || !PyTuple_Check(bl) ||
        PyTuple_GET_SIZE(bl) < 2) {
        PyErr_SetString(PyExc_RuntimeError, "DAQ core: a frame is not (first, n, ...)");
        goto fail;
    }
    if (as_ll(PyTuple_GET_ITEM(b0, 0), &first0) < 0 || as_ll(PyTuple_GET_ITEM(b0, 1), &n0) < 0 ||
        as_ll(PyTuple_GET_ITEM(bl, 0), &firstl) < 0 || as_ll(PyTuple_GET_ITEM(bl, 1), &nl) < 0)
        goto fail;
    if (span_begin(self, first0, n0, firstl + nl - 1) < 0) goto fail;
    Py_XSETREF(self->frames, frames);
    self->cframe = 0;
    return span_end(self, first0);
fail:
    Py_XDECREF(frames);
    return -1;
}

/* The frames kept in C on one side (in_use: the ones in use, else the read's) as the list the
 * Python side holds: (first, n, channels, codes, None) each. */
static PyObject *cframe_list(Core *self, int in_use) {
    int side = in_use ? 1 - self->cnext : self->cnext;
    PyObject *l = PyList_New(self->cf_n[side]);
    for (int i = 0; l != NULL && i < self->cf_n[side]; i++) {
        const CFrame *f = &self->cf[side][i];
        PyObject *t = Py_BuildValue("(LLLy#O)", f->first, f->n, f->ch, (const char *)f->codes,
                                    f->len, Py_None);
        if (t == NULL) Py_CLEAR(l);
        else PyList_SET_ITEM(l, i, t);
    }
    return l;
}

/* _use_frames for the frames the steady refill kept in C (use_frames' steps). */
static int use_cframe(Core *self) {
    const CFrame *f = self->cf[self->cnext];
    int nf = self->cf_n[self->cnext];
    if (span_begin(self, f[0].first, f[0].n, f[nf - 1].first + f[nf - 1].n - 1) < 0) return -1;
    long long first0 = f[0].first;
    Py_CLEAR(self->frames);
    self->cframe = 1;
    self->cnext = 1 - self->cnext;
    return span_end(self, first0);
}

/* ---- the port's descriptor, read and written here (pyserial's POSIX port: the same system
 * calls as its read and write, without the bytes objects they make) */
static double mono_s(void) {
    struct timespec ts;
    clock_gettime(CLOCK_MONOTONIC, &ts);
    return (double)ts.tv_sec + 1e-9 * (double)ts.tv_nsec;
}

/* poll's timeout for ``left`` s (< 0: none), in whole milliseconds rounded up */
static int poll_ms(double left) {
    if (left < 0.0) return -1;
    double ms = left * 1e3;
    return ms >= 2e9 ? 2000000000 : (int)ms + ((double)(int)ms < ms);
}

/* pyserial's exception for the errno in flight ("read failed: [Errno 5] ...", as it words it) */
static void port_raise(const char *what) {
    int e = errno;
    PyErr_Format(SerialException, "%s failed: [Errno %d] %s", what, e, strerror(e));
}

/* One wait on the descriptor, the GIL released; 1 ready, 0 timed out, -1 with an exception
 * (a signal's handler raising, or the port's error). */
static int port_poll(int fd, short events, double left) {
    for (;;) {
        struct pollfd pf = {fd, events, 0};
        int r, ms = poll_ms(left);
        Py_BEGIN_ALLOW_THREADS
        r = poll(&pf, 1, ms);
        Py_END_ALLOW_THREADS
        if (r >= 0) return r > 0;
        if (errno != EINTR) {
            port_raise(events == POLLIN ? "read" : "write");
            return -1;
        }
        if (PyErr_CheckSignals() < 0) return -1;
    }
}

/* All ``len`` bytes to the port: pyserial's write (a partial write waits for the port, within
 * the write timeout: SerialTimeoutException 'Write timeout'); 0, or -1 with pyserial's
 * exception. */
static int port_write(Core *self, const uint8_t *b, size_t len) {
    double t_out = self->port_write_timeout_s, deadline = t_out < 0.0 ? 0.0 : mono_s() + t_out;
    while (len > 0) {
        ssize_t r = write(self->port_fd, b, len);
        if (r > 0) {
            b += r;
            len -= (size_t)r;
            continue;
        }
        if (r < 0 && errno == EINTR) {
            if (PyErr_CheckSignals() < 0) return -1;
            continue;
        }
        if (r < 0 && errno != EAGAIN && errno != EWOULDBLOCK) {
            port_raise("write");
            return -1;
        }
        double left = t_out < 0.0 ? -1.0 : deadline - mono_s();
        int ready = t_out < 0.0 || left > 0.0 ? port_poll(self->port_fd, POLLOUT, left) : 0;
        if (ready < 0) return -1;
        if (ready == 0) {
            PyErr_SetString(SerialTimeoutException, "Write timeout");
            return -1;
        }
    }
    return 0;
}

/* SerialDaq._read(block=True) on the descriptor: what the port holds, or, after waiting up to
 * the port's timeout, the first byte and what came with it; into rbuf.  The count (0: nothing
 * came), or -1 with pyserial's exception (a port that reports data and reads none: the device
 * is gone, its words). */
static Py_ssize_t port_read(Core *self) {
    int fd = self->port_fd, waiting = 0;
    if (ioctl(fd, FIONREAD, &waiting) < 0) {
        port_raise("read");
        return -1;
    }
    if (waiting <= 0) {
        int ready = port_poll(fd, POLLIN, self->port_timeout_s);
        if (ready <= 0) return ready;
    }
    for (;;) {
        ssize_t r;
        Py_BEGIN_ALLOW_THREADS
        r = read(fd, self->rbuf, sizeof self->rbuf);
        Py_END_ALLOW_THREADS
        if (r > 0) return (Py_ssize_t)r;
        if (r == 0) {
            PyErr_SetString(SerialException, "device reports readiness to read but returned no "
                                             "data (device disconnected or multiple access on "
                                             "port?)");
            return -1;
        }
        if (errno == EAGAIN || errno == EWOULDBLOCK) return 0;
        if (errno != EINTR) {
            port_raise("read");
            return -1;
        }
        if (PyErr_CheckSignals() < 0) return -1;
    }
}

/* after a write: its time, its count (SerialDaq._write) */
static int note_write(Core *self) {
    PyObject *t = PyObject_CallNoArgs(self->now);
    if (t == NULL) return -1;
    int bad = PyObject_SetAttr((PyObject *)self, s_last_tx, t);
    Py_DECREF(t);
    if (bad < 0) return -1;
    self->pend_writes++;
    return 0;
}

/* after a read of ``got`` bytes: its count, the time of the data (SerialDaq._read) */
static int note_read(Core *self, Py_ssize_t got) {
    self->pend_reads++;
    if (got) {
        PyObject *t = PyObject_CallNoArgs(self->now);
        if (t == NULL) return -1;
        self->t_read = PyFloat_AsDouble(t);
        Py_DECREF(t);
        if (self->t_read == -1.0 && PyErr_Occurred()) return -1;
    }
    return 0;
}

/* The read's n bytes in rbuf: whole DATA frames are taken (kept in C), anything else goes
 * through the decoder (_feed, a bytes object made of it); a malformed DATA frame is counted
 * (_pump). */
static int take_read(Core *self, Py_ssize_t n) {
    PyObject *me = (PyObject *)self;
    const uint8_t *p = self->rbuf;
    /* whole, valid DATA frames only (at most CF_MAX), the decoder idle: each frame as the
     * decoder would hand it on (_feed), into cf[cnext] */
    uint8_t raws[CF_MAX][DAQ_MAX_ENCODED];
    int32_t lens[CF_MAX];
    int count = 0, whole = n > 0 && p[n - 1] == 0;
    for (Py_ssize_t at = 0; whole && at < n;) {
        const uint8_t *z = memchr(p + at, 0, (size_t)(n - at));
        Py_ssize_t k = z - (p + at);
        whole = count < CF_MAX && (lens[count] = data_frame(p + at, k, raws[count])) > 0;
        count++;
        at += k + 1;
    }
    int idle = whole ? decoder_idle(self) : 0;
    if (idle < 0) return -1;
    if (idle) {
        self->direct = 1;
        self->cf_n[self->cnext] = 0;
        for (int i = 0; i < count; i++) {
            self->pend_frames++;
            PyObject *r = on_data(self, raws[i], lens[i]);
            if (r != NULL) {
                Py_DECREF(r);
                continue;
            }
            if (!PyErr_ExceptionMatches(ProtocolError)) {
                self->direct = 0;
                return -1;
            }
            PyErr_Clear(); /* as _feed: counted, and on to the next frame */
            PyObject *dec = PyObject_GetAttr(me, s_decoder), *dst = NULL;
            if (dec != NULL) dst = PyObject_GetAttr(dec, s_stats);
            int bad = dst == NULL ? -1 : add_count(dst, s_malformed, 1);
            Py_XDECREF(dst);
            Py_XDECREF(dec);
            if (bad < 0) {
                self->direct = 0;
                return -1;
            }
        }
        self->direct = 0;
        return 0;
    }
    PyObject *b = PyBytes_FromStringAndSize((const char *)p, n);
    if (b == NULL) return -1;
    int bad = call_method1(me, s_feed, b);
    Py_DECREF(b);
    return bad;
}

/* SerialDaq._refill's steady state, the same steps in the same order: connected, nothing
 * fatal, no command awaiting its ACK, no fault; one run of queued outputs, nothing read ahead,
 * no backlog to skip.  Then: the clock read (_now), the OUTPUT frame and its write (_write), the
 * blocking read (_read), both on the port's descriptor or through its methods (its errors
 * mapped by _port_error), the DATA frames taken (kept here, or the decoder: _feed), a wait for
 * more (_await_frames) when none came, and the frames put to use (_use_frames).  False, with
 * nothing done, anywhere else: the Python refill then runs. */
static PyObject *Core_refill_steady(Core *self, PyObject *Py_UNUSED(ignored)) {
    PyObject *me = (PyObject *)self;
    if (!self->connected || self->q_n <= 0 || self->skip_backlog || self->q_runs == NULL ||
        !PyList_CheckExact(self->q_runs) || PyList_GET_SIZE(self->q_runs) != 0 ||
        self->in_frames == NULL || !PyList_CheckExact(self->in_frames) ||
        PyList_GET_SIZE(self->in_frames) != 0)
        Py_RETURN_FALSE;
    int ok = attr_none(me, s_fatal);
    if (ok <= 0) return ok < 0 ? NULL : Py_NewRef(Py_False);
    ok = attr_none(me, s_fault);
    if (ok <= 0) return ok < 0 ? NULL : Py_NewRef(Py_False);
    int busy = attr_true(me, s_pending);
    if (busy != 0) return busy < 0 ? NULL : Py_NewRef(Py_False);
    PyObject *ser = PyObject_GetAttr(me, s_ser);
    if (ser == NULL) return NULL;
    if (ser == Py_None) {
        Py_DECREF(ser);
        Py_RETURN_FALSE;
    }
    PyObject *now = PyObject_CallNoArgs(self->now);
    if (now == NULL) {
        Py_DECREF(ser);
        return NULL;
    }
    PyObject *result = NULL, *data = NULL;
    /* flush: the steady state's one OUTPUT frame */
    long long seq = self->tx_seq, n = self->q_n;
    self->tx_seq = (seq + 1) & 0xFFFF;
    self->pend_output_frames++;
    self->pend_outputs_sent += n;
    self->q_n = 0;
    self->progress_pending = 0;
    if (self->port_fd >= 0) { /* pyserial's POSIX port: its system calls, here */
        uint8_t out[DAQ_MAX_ENCODED + 1];
        Py_ssize_t k = encode_output(self, seq, self->q_first, n, out);
        if (k < 0) goto done;
        if (port_write(self, out, (size_t)k) < 0) {
            port_error(me, 1);
            goto done;
        }
        if (note_write(self) < 0) goto done;
        Py_ssize_t got = port_read(self);
        if (got < 0) {
            port_error(me, 0);
            goto done;
        }
        if (note_read(self, got) < 0) goto done;
        if (got > 0 && take_read(self, got) < 0) goto done;
    } else { /* any other port object: through its write and read */
        data = output_frame(self, seq, self->q_first, n);
        if (data == NULL) goto done;
        if (link_write(self, ser, data) < 0) goto done;
        Py_CLEAR(data);
        /* the blocking read, and its DATA frames */
        Py_ssize_t got = link_read(self, ser, &data);
        if (got < 0) goto done;
        if (data != NULL) { /* longer than rbuf: the decoder's */
            if (call_method1(me, s_feed, data) < 0) goto done;
        } else if (got > 0 && take_read(self, got) < 0) {
            goto done;
        }
    }
    if (self->cf_n[self->cnext] > 0) { /* the read's frames, kept here */
        if (!self->skip_backlog) {
            if (use_cframe(self) < 0) goto done;
            self->steady_refills++;
            result = Py_NewRef(Py_True);
            goto done;
        }
        /* a gap the read reported: the frames go to the list, for the backlog's rules */
        if (spill_cframes(self) < 0) goto done;
    }
    if (self->in_frames == NULL || !PyList_Check(self->in_frames) ||
        PyList_GET_SIZE(self->in_frames) == 0) {
        if (call_method1(me, s_await_frames, now) < 0) goto done;
    }
    if (self->skip_backlog) { /* a gap the read reported: the backlog's rules, in Python */
        PyObject *r = PyObject_CallMethodNoArgs(me, s_use_frames);
        if (r == NULL) goto done;
        Py_DECREF(r);
    } else if (use_frames(self) < 0) {
        goto done;
    }
    self->steady_refills++;
    result = Py_NewRef(Py_True);
done:
    self->direct = 0;
    self->cf_n[self->cnext] = 0; /* frames read and not used (an error): gone, as the list's */
    Py_XDECREF(data);
    Py_DECREF(now);
    Py_DECREF(ser);
    return result;
}

/* ------------------------------------------------------------------ attributes in C */
/* The counters kept here added to the driver's stats (``_stats``) and the decoder's; 0, or -1
 * with an exception (the counts then kept for the next try). */
static int sync_stats(Core *self) {
    if (!(self->pend_reads | self->pend_writes | self->pend_output_frames |
          self->pend_outputs_sent | self->pend_frames))
        return 0;
    PyObject *me = (PyObject *)self;
    PyObject *st = PyObject_GetAttr(me, s_raw_stats), *dec = NULL, *dst = NULL;
    int bad = st == NULL;
    if (!bad && self->pend_frames) {
        dec = PyObject_GetAttr(me, s_decoder);
        dst = dec == NULL ? NULL : PyObject_GetAttr(dec, s_stats);
        bad = dst == NULL || add_count(dst, s_frames, self->pend_frames) < 0;
        if (!bad) self->pend_frames = 0;
    }
    struct { PyObject *name; long long *n; } c[] = {
        {s_reads, &self->pend_reads}, {s_writes, &self->pend_writes},
        {s_output_frames, &self->pend_output_frames}, {s_outputs_sent, &self->pend_outputs_sent},
    };
    for (size_t i = 0; !bad && i < sizeof c / sizeof c[0]; i++) {
        if (*c[i].n == 0) continue;
        bad = add_count(st, c[i].name, *c[i].n) < 0;
        if (!bad) *c[i].n = 0;
    }
    Py_XDECREF(dst);
    Py_XDECREF(dec);
    Py_XDECREF(st);
    return bad ? -1 : 0;
}

/* stats: the driver's DaqStats with the counters kept here added first */
static PyObject *Core_get_stats(Core *self, void *Py_UNUSED(closure)) {
    if (sync_stats(self) < 0) return NULL;
    return PyObject_GetAttr((PyObject *)self, s_raw_stats);
}

static int Core_set_stats(Core *self, PyObject *v, void *Py_UNUSED(closure)) {
    if (v == NULL) {
        PyErr_SetString(PyExc_AttributeError, "stats cannot be deleted");
        return -1;
    }
    if (PyObject_SetAttr((PyObject *)self, s_raw_stats, v) < 0) return -1;
    self->pend_reads = self->pend_writes = self->pend_output_frames = 0;
    self->pend_outputs_sent = self->pend_frames = 0; /* a new stats object counts from its own */
    return 0;
}

/* None or an int (in C: the value and whether there is one) */
static PyObject *opt_get(long long v, char has) {
    return has ? PyLong_FromLongLong(v) : Py_NewRef(Py_None);
}

static int opt_set(PyObject *v, long long *out, char *has, const char *name) {
    if (v == NULL || v == Py_None) {
        *has = 0;
        return 0;
    }
    if (!PyLong_Check(v)) {
        PyErr_Format(PyExc_TypeError, "%s must be None or an int", name);
        return -1;
    }
    long long x = PyLong_AsLongLong(v);
    if (x == -1 && PyErr_Occurred()) return -1;
    *out = x;
    *has = 1;
    return 0;
}

static PyObject *Core_get_rx_seq(Core *self, void *Py_UNUSED(c)) {
    return opt_get(self->rx_seq, self->has_rx_seq);
}

static int Core_set_rx_seq(Core *self, PyObject *v, void *Py_UNUSED(c)) {
    return opt_set(v, &self->rx_seq, &self->has_rx_seq, "_rx_seq");
}

static PyObject *Core_get_expect_idx(Core *self, void *Py_UNUSED(c)) {
    return opt_get(self->expect_idx, self->has_expect);
}

static int Core_set_expect_idx(Core *self, PyObject *v, void *Py_UNUSED(c)) {
    return opt_set(v, &self->expect_idx, &self->has_expect, "_expect_idx");
}

/* _frames: the last refill's frames, a list of (first, n, channels, codes, None); the one frame
 * the steady refill kept in C as such a list (made when read: diagnostics and rare paths) */
static PyObject *Core_get_frames(Core *self, void *Py_UNUSED(c)) {
    if (self->cframe) return cframe_list(self, 1);
    return self->frames != NULL ? Py_NewRef(self->frames) : PyList_New(0);
}

static int Core_set_frames(Core *self, PyObject *v, void *Py_UNUSED(c)) {
    if (v == NULL) {
        PyErr_SetString(PyExc_AttributeError, "_frames cannot be deleted");
        return -1;
    }
    Py_XSETREF(self->frames, Py_NewRef(v));
    self->cframe = 0;
    return 0;
}

/* _codes: the current frame's codes (bytes; made when read) */
static PyObject *Core_get_codes(Core *self, void *Py_UNUSED(c)) {
    return PyBytes_FromStringAndSize((const char *)self->cp, self->cp == NULL ? 0 : self->clen);
}

static int Core_set_codes(Core *self, PyObject *v, void *Py_UNUSED(c)) {
    if (v == NULL) {
        PyErr_SetString(PyExc_AttributeError, "_codes cannot be deleted");
        return -1;
    }
    use_codes(self, v);
    return 0;
}

static PyGetSetDef Core_getset[] = {
    {"_frames", (getter)Core_get_frames, (setter)Core_set_frames,
     "The last refill's frames: (first, n, channels, codes, None) each.", NULL},
    {"_codes", (getter)Core_get_codes, (setter)Core_set_codes,
     "The current frame's codes (the DATA frame's int16 payload).", NULL},
    {"stats", (getter)Core_get_stats, (setter)Core_set_stats,
     "The link counters (DaqStats; the per-block ones are kept in C until read).", NULL},
    {"_rx_seq", (getter)Core_get_rx_seq, (setter)Core_set_rx_seq,
     "The last device frame's sequence number (None before the first).", NULL},
    {"_expect_idx", (getter)Core_get_expect_idx, (setter)Core_set_expect_idx,
     "The sample index the next DATA frame should start at (None before the first).", NULL},
    {NULL, NULL, NULL, NULL, NULL},
};

/* ------------------------------------------------------------------ the type */
static int Core_traverse(Core *self, visitproc visit, void *arg) {
    Py_VISIT(self->codes);
    Py_VISIT(self->frames);
    Py_VISIT(self->k_off);
    Py_VISIT(self->now);
    Py_VISIT(self->obuf);
    Py_VISIT(self->q_runs);
    Py_VISIT(self->in_frames);
    Py_VISIT(self->t_ref);
    return 0;
}

static int Core_clear(Core *self) {
    Py_CLEAR(self->codes);
    Py_CLEAR(self->frames);
    Py_CLEAR(self->k_off);
    Py_CLEAR(self->now);
    Py_CLEAR(self->obuf);
    Py_CLEAR(self->q_runs);
    Py_CLEAR(self->in_frames);
    Py_CLEAR(self->t_ref);
    return 0;
}

static void Core_dealloc(Core *self) {
    PyObject_GC_UnTrack(self);
    Core_clear(self);
    Py_TYPE(self)->tp_free((PyObject *)self);
}

static PyObject *Core_new(PyTypeObject *type, PyObject *args, PyObject *kwds) {
    (void)args;
    (void)kwds;
    Core *self = (Core *)type->tp_alloc(type, 0);
    if (self == NULL) return NULL;
    self->k_off = Py_NewRef(Py_None);
    self->t_ref = Py_NewRef(Py_None);
    PyObject *none = PyBytes_FromStringAndSize(NULL, 0);
    if (none == NULL) {
        Py_DECREF(self);
        return NULL;
    }
    use_codes(self, none);
    Py_DECREF(none);
    self->ch = 1;
    self->period_s = 1.0;
    self->delay_samples = -1;
    self->port_fd = -1;
    self->port_timeout_s = self->port_write_timeout_s = -1.0;
    return (PyObject *)self;
}

#define M(name, type, field) {name, type, offsetof(Core, field), 0, NULL}
static PyMemberDef Core_members[] = {
    M("_j", T_LONGLONG, j),
    M("_fn", T_LONGLONG, fn),
    M("_f0", T_LONGLONG, f0),
    M("_fi", T_LONGLONG, fi),
    M("_ch", T_LONGLONG, ch),
    M("cur_id", T_LONGLONG, cur_id),
    M("_last", T_LONGLONG, last),
    M("_q_first", T_LONGLONG, q_first),
    M("_q_n", T_LONGLONG, q_n),
    M("vout", T_DOUBLE, vout),
    M("_lo0", T_DOUBLE, lo0),
    M("_lsb0", T_DOUBLE, lsb0),
    M("_ref", T_DOUBLE, ref),
    M("period_s", T_DOUBLE, period_s),
    M("_blate", T_DOUBLE, blate),
    M("_t_read", T_DOUBLE, t_read),
    M("_k_off", T_OBJECT_EX, k_off),
    M("_now", T_OBJECT_EX, now),
    M("_obuf", T_OBJECT_EX, obuf),
    M("_q_runs", T_OBJECT_EX, q_runs),
    M("_in_frames", T_OBJECT_EX, in_frames),
    M("_tx_seq", T_LONGLONG, tx_seq),
    M("_t_ref", T_OBJECT_EX, t_ref),
    M("device_flags", T_LONGLONG, device_flags),
    M("delay_samples", T_LONGLONG, delay_samples),
    M("_steady_refills", T_LONGLONG, steady_refills),
    M("_port_fd", T_INT, port_fd),
    M("_port_timeout_s", T_DOUBLE, port_timeout_s),
    M("_port_write_timeout_s", T_DOUBLE, port_write_timeout_s),
    M("armed", T_BOOL, armed),
    M("_arm_confirmed", T_BOOL, arm_confirmed),
    M("_measuring", T_BOOL, measuring),
    M("_skip_backlog", T_BOOL, skip_backlog),
    M("_progress_pending", T_BOOL, progress_pending),
    M("connected", T_BOOL, connected),
    {NULL, 0, 0, 0, NULL},
};
#undef M

static PyMethodDef Core_methods[] = {
    {"next_sample", (PyCFunction)Core_next_sample, METH_NOARGS,
     "Advance to the next sample (a refill when the frames are used up); the loop's tick."},
    {"monitor_V", (PyCFunction)Core_monitor_V, METH_NOARGS,
     "The monitor channel (1) of the current sample, volts at the ADC (nan without one)."},
    {"lateness_s", (PyCFunction)Core_lateness_s, METH_NOARGS,
     "How late the current sample is handled, s (0 when early)."},
    {"backlog_s", (PyCFunction)Core_backlog_s, METH_NOARGS,
     "Samples received beyond the current sample's frame, times the period."},
    {"read_vout", (PyCFunction)Core_read_vout, METH_NOARGS,
     "The current sample's channel 0, volts at the ADC."},
    {"queue_output", (PyCFunction)Core_queue_output, METH_O,
     "Queue a DAC code for the current sample (the last write in a tick wins)."},
    {"_output_frame", (PyCFunction)(void (*)(void))Core_output_frame, METH_FASTCALL,
     "The OUTPUT frame (seq, first, n) of the codes in _obuf, as wire bytes."},
    {"_on_data", (PyCFunction)Core_on_data, METH_O, "Take a checked raw DATA frame."},
    {"_take", (PyCFunction)Core_take, METH_O,
     "Take a read that is one whole DATA frame (True), or leave it to the decoder (False)."},
    {"_refill_steady", (PyCFunction)Core_refill_steady, METH_NOARGS,
     "The refill's steady state in one call (True), or nothing done (False)."},
    {NULL, NULL, 0, NULL},
};

static PyTypeObject CoreType = {
    PyVarObject_HEAD_INIT(NULL, 0).tp_name = "gripperd.drivers._daqcore.Core",
    .tp_doc = "The DAQ driver's per-sample and per-frame state and path (C).",
    .tp_basicsize = sizeof(Core),
    .tp_flags = Py_TPFLAGS_DEFAULT | Py_TPFLAGS_BASETYPE | Py_TPFLAGS_HAVE_GC,
    .tp_new = Core_new,
    .tp_dealloc = (destructor)Core_dealloc,
    .tp_traverse = (traverseproc)Core_traverse,
    .tp_clear = (inquiry)Core_clear,
    .tp_members = Core_members,
    .tp_methods = Core_methods,
    .tp_getset = Core_getset,
};

/* ------------------------------------------------------------------ the analog amplifier's write
 * AmpCore: the base class of drivers/hvamp.py AnalogHVAmp when this extension is built
 * (PyAmpCore, drivers/daq_core.py, is the same in Python): clamp to [0, max_voltage_V] (NaN ->
 * 0), limit the slew per sample, quantise to the DAC code, queue it on the DAQ.  On a DAQ whose
 * core is this one, the DAQ's state is read and the code queued in C; on any other DacLink
 * through its Python attributes. */
typedef struct {
    PyObject_HEAD
    PyObject *daq;
    double max_voltage_V, slew, code_per_V, code_off, last, prev;
    long long top, tick, clamped, slewed;
} AmpCore;

static PyObject *link_zero(PyObject *daq) {
    PyObject *z = PyObject_GetAttrString(daq, "zero_code");
    if (z == NULL) return NULL;
    PyObject *r = PyObject_CallMethod(daq, "queue_output", "O", z);
    Py_DECREF(z);
    return r;
}

static PyObject *AmpCore_write_voltage(AmpCore *self, PyObject *arg) {
    double volts = PyFloat_AsDouble(arg);
    if (volts == -1.0 && PyErr_Occurred()) return NULL;
    PyObject *daq = self->daq;
    if (daq == NULL) {
        PyErr_SetString(PyExc_RuntimeError, "amplifier: no DAQ");
        return NULL;
    }
    int fast = PyObject_TypeCheck(daq, &CoreType);
    int armed;
    long long t;
    if (fast) {
        armed = ((Core *)daq)->armed;
        t = ((Core *)daq)->cur_id;
    } else {
        PyObject *a = PyObject_GetAttrString(daq, "armed");
        if (a == NULL) return NULL;
        armed = PyObject_IsTrue(a);
        Py_DECREF(a);
        if (armed < 0) return NULL;
        PyObject *c = PyObject_GetAttrString(daq, "cur_id");
        if (c == NULL) return NULL;
        t = PyLong_AsLongLong(c);
        Py_DECREF(c);
        if (t == -1 && PyErr_Occurred()) return NULL;
    }
    if (!armed) {
        self->last = self->prev = 0.0;
        return link_zero(daq);
    }
    if (volts > 0.0) { /* NaN fails this */
        if (volts > self->max_voltage_V) {
            volts = self->max_voltage_V;
            self->clamped++;
        }
    } else {
        volts = 0.0;
    }
    if (t != self->tick) {
        self->tick = t;
        self->prev = self->last;
    }
    double prev = self->prev, s = self->slew;
    if (volts > prev + s) {
        volts = prev + s;
        self->slewed++;
    } else if (volts < prev - s) {
        volts = prev - s;
        self->slewed++;
    }
    self->last = volts;
    double x = volts * self->code_per_V + self->code_off; /* >= 0.5: the cast floors (int()) */
    long code = x < 65536.0 ? (long)x + DAQ_CODE_MIN : DAQ_CODE_MAX + 1L;
    if (code >= self->top) code = (long)self->top;
    if (fast) {
        if (code < DAQ_CODE_MIN || code > DAQ_CODE_MAX) {
            PyErr_Format(PyExc_ValueError, "DAC code %ld is not an int in %d..%d", code,
                         DAQ_CODE_MIN, DAQ_CODE_MAX);
            return NULL;
        }
        if (queue_code((Core *)daq, code) < 0) return NULL;
        Py_RETURN_NONE;
    }
    return PyObject_CallMethod(daq, "queue_output", "l", code);
}

static int AmpCore_traverse(AmpCore *self, visitproc visit, void *arg) {
    Py_VISIT(self->daq);
    return 0;
}

static int AmpCore_clear(AmpCore *self) {
    Py_CLEAR(self->daq);
    return 0;
}

static void AmpCore_dealloc(AmpCore *self) {
    PyObject_GC_UnTrack(self);
    AmpCore_clear(self);
    Py_TYPE(self)->tp_free((PyObject *)self);
}

static PyObject *AmpCore_new(PyTypeObject *type, PyObject *args, PyObject *kwds) {
    (void)args;
    (void)kwds;
    AmpCore *self = (AmpCore *)type->tp_alloc(type, 0);
    if (self != NULL) self->tick = -1;
    return (PyObject *)self;
}

#define A(name, type, field) {name, type, offsetof(AmpCore, field), 0, NULL}
static PyMemberDef AmpCore_members[] = {
    A("_daq", T_OBJECT_EX, daq),
    A("max_voltage_V", T_DOUBLE, max_voltage_V),
    A("_slew", T_DOUBLE, slew),
    A("_code_per_V", T_DOUBLE, code_per_V),
    A("_code_off", T_DOUBLE, code_off),
    A("_last", T_DOUBLE, last),
    A("_prev", T_DOUBLE, prev),
    A("_top", T_LONGLONG, top),
    A("_tick", T_LONGLONG, tick),
    A("clamped", T_LONGLONG, clamped),
    A("slewed", T_LONGLONG, slewed),
    {NULL, 0, 0, 0, NULL},
};
#undef A

static PyMethodDef AmpCore_methods[] = {
    {"write_voltage", (PyCFunction)AmpCore_write_voltage, METH_O,
     "Command the actuator voltage for the interval that starts at the current sample."},
    {NULL, NULL, 0, NULL},
};

static PyTypeObject AmpCoreType = {
    PyVarObject_HEAD_INIT(NULL, 0).tp_name = "gripperd.drivers._daqcore.AmpCore",
    .tp_doc = "The analog amplifier's per-sample write (C).",
    .tp_basicsize = sizeof(AmpCore),
    .tp_flags = Py_TPFLAGS_DEFAULT | Py_TPFLAGS_BASETYPE | Py_TPFLAGS_HAVE_GC,
    .tp_new = AmpCore_new,
    .tp_dealloc = (destructor)AmpCore_dealloc,
    .tp_traverse = (traverseproc)AmpCore_traverse,
    .tp_clear = (inquiry)AmpCore_clear,
    .tp_members = AmpCore_members,
    .tp_methods = AmpCore_methods,
};

/* ------------------------------------------------------------------ the module */
static int intern(PyObject **slot, const char *name) {
    *slot = PyUnicode_InternFromString(name);
    return *slot == NULL ? -1 : 0;
}

static PyModuleDef module = {
    PyModuleDef_HEAD_INIT, .m_name = "gripperd.drivers._daqcore",
    .m_doc = "The DAQ driver's per-sample and per-frame path in C (drivers/_daqcore.c).",
    .m_size = -1,
};

PyMODINIT_FUNC PyInit__daqcore(void) {
    struct { PyObject **slot; const char *name; } names[] = {
        {&s_refill, "_refill"}, {&s_scale, "_scale"}, {&s_decoder, "decoder"}, {&s_buf, "_buf"},
        {&s_discarding, "_discarding"}, {&s_frames, "frames"},
        {&s_stats, "stats"}, {&s_echoes, "_echoes"}, {&s_seq_gaps, "seq_gaps"},
        {&s_lost_samples, "lost_samples"}, {&s_lost_spans, "lost_spans"},
        {&s_out_of_order, "out_of_order"}, {&s_late_arrival_frames, "late_arrival_frames"},
        {&s_saturated_samples, "saturated_samples"},
        {&s_late_output_frames, "late_output_frames"},
        {&s_clamped_output_frames, "clamped_output_frames"},
        {&s_tx_overrun_frames, "tx_overrun_frames"},
        {&s_delay_mismatch_frames, "delay_mismatch_frames"},
        {&s_fatal, "_fatal"}, {&s_fault, "_fault"}, {&s_pending, "_pending"},
        {&s_raw_stats, "_stats"}, {&s_output_frames, "output_frames"},
        {&s_outputs_sent, "outputs_sent"}, {&s_feed, "_feed"},
        {&s_await_frames, "_await_frames"}, {&s_use_frames, "_use_frames"},
        {&s_malformed, "malformed"}, {&s_ser, "_ser"}, {&s_write_port, "write"},
        {&s_read_port, "read"}, {&s_in_waiting, "in_waiting"}, {&s_last_tx, "_last_tx"},
        {&s_writes, "writes"}, {&s_reads, "reads"}, {&s_max_backlog, "max_backlog_samples"},
        {&s_next_k, "_next_k"}, {&s_flush, "flush"},
    };
    for (size_t i = 0; i < sizeof names / sizeof names[0]; i++)
        if (intern(names[i].slot, names[i].name) < 0) return NULL;
    PyObject *proto = PyImport_ImportModule("gripperd.drivers.daq_protocol");
    if (proto == NULL) return NULL;
    ProtocolError = PyObject_GetAttrString(proto, "ProtocolError");
    Py_DECREF(proto);
    if (ProtocolError == NULL) return NULL;
    PyObject *serial = PyImport_ImportModule("serial");
    if (serial == NULL) return NULL;
    SerialException = PyObject_GetAttrString(serial, "SerialException");
    SerialTimeoutException = PyObject_GetAttrString(serial, "SerialTimeoutException");
    Py_DECREF(serial);
    if (SerialException == NULL || SerialTimeoutException == NULL) return NULL;
    if (PyType_Ready(&CoreType) < 0 || PyType_Ready(&AmpCoreType) < 0) return NULL;
    PyObject *m = PyModule_Create(&module);
    if (m == NULL) return NULL;
    if (PyModule_AddObjectRef(m, "Core", (PyObject *)&CoreType) < 0 ||
        PyModule_AddObjectRef(m, "AmpCore", (PyObject *)&AmpCoreType) < 0 ||
        PyModule_AddIntConstant(m, "OUTPUT_CODES_AT", OUT_AT) < 0 ||
        PyModule_AddIntConstant(m, "MAX_OUTPUTS_PER_FRAME", MAX_OUTPUTS_PER_FRAME) < 0 ||
        PyModule_AddIntConstant(m, "DATA_CODES_AT", 24) < 0 ||
        PyModule_AddIntConstant(m, "MAX_FRAME", DAQ_MAX_FRAME) < 0) {
        Py_DECREF(m);
        return NULL;
    }
    return m;
}
