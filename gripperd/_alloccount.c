/* Counts the calls into the interpreter's memory allocators: gripperd._alloccount.
 *
 * A measuring tool for the tests and the bench (bench/devclock.py): "the bench path allocates
 * nothing in steady state" is a count of zero between start() and stop().  start() puts a hook
 * in front of the allocators of the three domains (PYMEM_DOMAIN_RAW, _MEM, _OBJ: the hook calls
 * the allocator it replaced, as tracemalloc does); every malloc, calloc and realloc the thread
 * that called start() makes is counted (another thread's, e.g. an in-process emulator's, is
 * not), frees are not.  What CPython's free lists recycle (floats, small tuples) is no call and is not
 * counted: that is no allocation.  stop() puts the allocators back and returns the count.
 * pause() and resume() leave out what runs between them (a stand-in for the operating system's
 * side of a port, say); neither allocates.
 */
#define PY_SSIZE_T_CLEAN
#include <Python.h>
#include <pthread.h>

#define DOMAINS 3

static const PyMemAllocatorDomain domain[DOMAINS] = {PYMEM_DOMAIN_RAW, PYMEM_DOMAIN_MEM,
                                                      PYMEM_DOMAIN_OBJ};
static PyMemAllocatorEx saved[DOMAINS];
static unsigned long long calls[DOMAINS];
static int counting, paused;
static pthread_t owner; /* the thread whose calls are counted */

static void *hook_malloc(void *ctx, size_t size) {
    PyMemAllocatorEx *a = ctx;
    if (!paused && pthread_equal(pthread_self(), owner)) calls[a - saved]++;
    return a->malloc(a->ctx, size);
}

static void *hook_calloc(void *ctx, size_t nelem, size_t elsize) {
    PyMemAllocatorEx *a = ctx;
    if (!paused && pthread_equal(pthread_self(), owner)) calls[a - saved]++;
    return a->calloc(a->ctx, nelem, elsize);
}

static void *hook_realloc(void *ctx, void *ptr, size_t size) {
    PyMemAllocatorEx *a = ctx;
    if (!paused && pthread_equal(pthread_self(), owner)) calls[a - saved]++;
    return a->realloc(a->ctx, ptr, size);
}

static void hook_free(void *ctx, void *ptr) {
    PyMemAllocatorEx *a = ctx;
    a->free(a->ctx, ptr);
}

static PyObject *start(PyObject *Py_UNUSED(m), PyObject *Py_UNUSED(ignored)) {
    if (counting) {
        PyErr_SetString(PyExc_RuntimeError, "the allocation count is already running");
        return NULL;
    }
    for (int d = 0; d < DOMAINS; d++) {
        PyMem_GetAllocator(domain[d], &saved[d]);
        calls[d] = 0;
    }
    paused = 0;
    owner = pthread_self();
    for (int d = 0; d < DOMAINS; d++) {
        PyMemAllocatorEx hook = {&saved[d], hook_malloc, hook_calloc, hook_realloc, hook_free};
        PyMem_SetAllocator(domain[d], &hook);
    }
    counting = 1;
    Py_RETURN_NONE;
}

/* (raw, mem, obj) calls since start(), read without stopping (the tuple is made after) */
static PyObject *counts(PyObject *Py_UNUSED(m), PyObject *Py_UNUSED(ignored)) {
    unsigned long long c[DOMAINS];
    for (int d = 0; d < DOMAINS; d++) c[d] = calls[d];
    return Py_BuildValue("(KKK)", c[0], c[1], c[2]);
}

static PyObject *count_pause(PyObject *Py_UNUSED(m), PyObject *Py_UNUSED(ignored)) {
    paused = 1;
    Py_RETURN_NONE;
}

static PyObject *count_resume(PyObject *Py_UNUSED(m), PyObject *Py_UNUSED(ignored)) {
    paused = 0;
    Py_RETURN_NONE;
}

static PyObject *stop(PyObject *Py_UNUSED(m), PyObject *Py_UNUSED(ignored)) {
    if (!counting) {
        PyErr_SetString(PyExc_RuntimeError, "the allocation count is not running");
        return NULL;
    }
    unsigned long long total = 0;
    for (int d = 0; d < DOMAINS; d++) {
        PyMem_SetAllocator(domain[d], &saved[d]);
        total += calls[d];
    }
    counting = paused = 0;
    return PyLong_FromUnsignedLongLong(total);
}

static PyMethodDef methods[] = {
    {"start", start, METH_NOARGS, "start() -- count the allocator calls from here on"},
    {"counts", counts, METH_NOARGS,
     "counts() -> (raw, mem, obj): the calls so far in each domain, the count going on"},
    {"pause", count_pause, METH_NOARGS, "pause() -- leave what follows out of the count"},
    {"resume", count_resume, METH_NOARGS, "resume() -- count again"},
    {"stop", stop, METH_NOARGS, "stop() -> int: the allocators restored; the calls since start()"},
    {NULL, NULL, 0, NULL},
};

static PyModuleDef module = {
    PyModuleDef_HEAD_INIT, "_alloccount",
    "Counts the calls into the interpreter's memory allocators (start, counts, pause, resume, stop).", -1,
    methods, NULL, NULL, NULL, NULL,
};

PyMODINIT_FUNC PyInit__alloccount(void) { return PyModule_Create(&module); }
