/* Resuming suspended b-thread generators without replaying them (CPython 3.11).
 *
 * The compiler keeps one suspended generator per local state and explores each outgoing event on a copy:
 *   slots(gen)          the generator's frame: (frame state, last instruction, locals + cells + free vars +
 *                       value stack), NULL slots as the module's NULL marker;
 *   clone(gen, values)  a new suspended generator of the same code at the same instruction whose slots are
 *                       `values` (the Python side copies the mutable ones);
 *   discard(gen)        mark a generator, and those on its stack (`yield from`, a `for` over a generator),
 *                       finished without running their `finally` code;
 *   frame_cells(values) the ids of the cells among a frame's slots and those of the generators on its stack;
 *   set_layout(s)       a set's or frozenset's hash table (mask, fill, finger, slot of each element in
 *                       iteration order, dummy slots): two sets with equal elements and equal layouts
 *                       behave alike under every later operation;
 *   set_copy(s, keys)   a set with exactly the table of `s`, its elements replaced by `keys` (in order);
 *   enc(keys, value, out, memo), enc_all(keys, values, out, memo), enc_init(tags, Event, Sync, EventSet)
 *                       the fast path of the true-key encoder (keys.py);
 *   copy_fast(copier, values, memo, known, ext)
 *                       the fast path of copying a frame's slots (keys.py);
 *   guard_install(funcs, exc, decide), guard(on)
 *                       while on, a call of a builtin in `funcs` (random, clocks, urandom, ...) from a file
 *                       that `decide` refuses raises `exc` naming it, at the caller's line.
 */
#define PY_SSIZE_T_CLEAN
#define Py_BUILD_CORE_MODULE
#include <Python.h>
#include "internal/pycore_frame.h"

#if PY_VERSION_HEX < 0x030B0000 || PY_VERSION_HEX >= 0x030C0000
#error "resume.c supports CPython 3.11 only"
#endif

static PyObject *null_marker;  /* stands for a NULL slot (an unbound local) */

static int is_generator(PyObject *o) { return PyGen_CheckExact(o); }

static PyObject *slots(PyObject *self, PyObject *arg) {
    if (!is_generator(arg)) {
        PyErr_SetString(PyExc_TypeError, "slots() takes a generator");
        return NULL;
    }
    PyGenObject *gen = (PyGenObject *)arg;
    if (gen->gi_frame_state >= FRAME_EXECUTING)
        return Py_BuildValue("(ii())", (int)gen->gi_frame_state, -1);
    _PyInterpreterFrame *f = (_PyInterpreterFrame *)gen->gi_iframe;
    PyObject *out = PyTuple_New(f->stacktop);
    if (out == NULL)
        return NULL;
    for (int i = 0; i < f->stacktop; i++) {
        PyObject *v = f->localsplus[i];
        if (v == NULL)
            v = null_marker;
        Py_INCREF(v);
        PyTuple_SET_ITEM(out, i, v);
    }
    PyObject *res = Py_BuildValue("(iiN)", (int)gen->gi_frame_state, _PyInterpreterFrame_LASTI(f), out);
    return res;
}

static PyObject *gen_clone(PyObject *self, PyObject *args) {
    PyObject *src_obj, *values;
    if (!PyArg_ParseTuple(args, "OO!", &src_obj, &PyTuple_Type, &values))
        return NULL;
    if (!is_generator(src_obj)) {
        PyErr_SetString(PyExc_TypeError, "clone() takes a generator");
        return NULL;
    }
    PyGenObject *src = (PyGenObject *)src_obj;
    if (src->gi_frame_state != FRAME_SUSPENDED && src->gi_frame_state != FRAME_CREATED) {
        PyErr_SetString(PyExc_ValueError, "clone() takes a created or suspended generator");
        return NULL;
    }
    _PyInterpreterFrame *sf = (_PyInterpreterFrame *)src->gi_iframe;
    Py_ssize_t n = PyTuple_GET_SIZE(values);
    if (n != sf->stacktop) {
        PyErr_SetString(PyExc_ValueError, "clone(): one value per frame slot");
        return NULL;
    }
    PyCodeObject *code = (PyCodeObject *)src->gi_code;
    PyGenObject *gen = PyObject_GC_NewVar(PyGenObject, &PyGen_Type, code->co_nlocalsplus + code->co_stacksize);
    if (gen == NULL)
        return NULL;
    gen->gi_code = (PyCodeObject *)Py_NewRef(src->gi_code);
    gen->gi_weakreflist = NULL;
    gen->gi_name = Py_NewRef(src->gi_name);
    gen->gi_qualname = Py_NewRef(src->gi_qualname);
    gen->gi_exc_state.exc_value = Py_XNewRef(src->gi_exc_state.exc_value);
    gen->gi_exc_state.previous_item = NULL;
    gen->gi_origin_or_finalizer = NULL;  /* coroutines' and async generators' only (not set for generators) */
    gen->gi_hooks_inited = 0;
    gen->gi_closed = 0;
    gen->gi_running_async = 0;
    gen->gi_frame_state = src->gi_frame_state;
    _PyInterpreterFrame *df = (_PyInterpreterFrame *)gen->gi_iframe;
    df->f_func = (PyFunctionObject *)Py_NewRef(sf->f_func);
    df->f_globals = sf->f_globals;
    df->f_builtins = sf->f_builtins;
    df->f_locals = NULL;
    df->f_code = (PyCodeObject *)Py_NewRef(sf->f_code);
    df->frame_obj = NULL;
    df->previous = NULL;
    df->prev_instr = sf->prev_instr;
    df->stacktop = sf->stacktop;
    df->is_entry = false;
    df->owner = FRAME_OWNED_BY_GENERATOR;
    for (Py_ssize_t i = 0; i < n; i++) {
        PyObject *v = PyTuple_GET_ITEM(values, i);
        df->localsplus[i] = v == null_marker ? NULL : Py_NewRef(v);
    }
    PyObject_GC_Track(gen);
    return (PyObject *)gen;
}

static int add_cells(PyObject *out, PyObject *const *slots, Py_ssize_t n, int depth) {
    for (Py_ssize_t i = 0; i < n; i++) {
        PyObject *v = slots[i];
        if (v == NULL)
            continue;
        if (PyCell_Check(v)) {
            PyObject *id = PyLong_FromVoidPtr(v);
            if (id == NULL || PySet_Add(out, id) < 0) {
                Py_XDECREF(id);
                return -1;
            }
            Py_DECREF(id);
        } else if (PyGen_CheckExact(v) && depth < 100) {
            PyGenObject *g = (PyGenObject *)v;
            if (g->gi_frame_state < FRAME_EXECUTING) {
                _PyInterpreterFrame *f = (_PyInterpreterFrame *)g->gi_iframe;
                if (add_cells(out, f->localsplus, f->stacktop, depth + 1) < 0)
                    return -1;
            }
        }
    }
    return 0;
}

/* frame_cells(values): the ids of the cells among a frame's slot values and those of the generators on its
 * stack (keys.frame_cells). */
static PyObject *frame_cells(PyObject *self, PyObject *arg) {
    if (!PyTuple_Check(arg)) {
        PyErr_SetString(PyExc_TypeError, "frame_cells() takes a tuple");
        return NULL;
    }
    PyObject *out = PySet_New(NULL);
    if (out == NULL)
        return NULL;
    if (add_cells(out, &PyTuple_GET_ITEM(arg, 0), PyTuple_GET_SIZE(arg), 0) < 0) {
        Py_DECREF(out);
        return NULL;
    }
    return out;
}

static void discard_gen(PyGenObject *gen, int depth) {
    if (gen->gi_frame_state != FRAME_SUSPENDED && gen->gi_frame_state != FRAME_CREATED)
        return;
    _PyInterpreterFrame *f = (_PyInterpreterFrame *)gen->gi_iframe;
    for (int i = 0; i < f->stacktop && depth < 100; i++)
        if (f->localsplus[i] != NULL && PyGen_CheckExact(f->localsplus[i]))
            discard_gen((PyGenObject *)f->localsplus[i], depth + 1);
    gen->gi_frame_state = FRAME_COMPLETED;  /* its frame is cleared when it is freed; no close() */
}

static PyObject *discard(PyObject *self, PyObject *arg) {
    if (!is_generator(arg)) {
        PyErr_SetString(PyExc_TypeError, "discard() takes a generator");
        return NULL;
    }
    discard_gen((PyGenObject *)arg, 0);
    Py_RETURN_NONE;
}

static PyObject *set_layout(PyObject *self, PyObject *arg) {
    if (!PyAnySet_Check(arg)) {
        PyErr_SetString(PyExc_TypeError, "set_layout() takes a set or frozenset");
        return NULL;
    }
    PySetObject *s = (PySetObject *)arg;
    PyObject *used = PyTuple_New(s->used), *dummies = PyList_New(0);
    if (used == NULL || dummies == NULL) {
        Py_XDECREF(used);
        Py_XDECREF(dummies);
        return NULL;
    }
    Py_ssize_t k = 0;
    for (Py_ssize_t i = 0; i <= s->mask; i++) {
        PyObject *key = s->table[i].key;
        if (key == NULL)
            continue;
        PyObject *pos = PyLong_FromSsize_t(i);
        if (pos == NULL)
            goto fail;
        if (key == _PySet_Dummy) {
            int r = PyList_Append(dummies, pos);
            Py_DECREF(pos);
            if (r < 0)
                goto fail;
        } else if (k < s->used) {
            PyTuple_SET_ITEM(used, k++, pos);
        } else {
            Py_DECREF(pos);
        }
    }
    PyObject *dummy_slots = PyList_AsTuple(dummies);
    Py_DECREF(dummies);
    if (dummy_slots == NULL) {
        Py_DECREF(used);
        return NULL;
    }
    return Py_BuildValue("(nnnNN)", s->mask, s->fill, s->finger, used, dummy_slots);
fail:
    Py_DECREF(used);
    Py_DECREF(dummies);
    return NULL;
}

static PyObject *set_copy(PyObject *self, PyObject *args) {
    PyObject *src_obj, *keys;
    if (!PyArg_ParseTuple(args, "O!O!", &PySet_Type, &src_obj, &PyTuple_Type, &keys))
        return NULL;
    PySetObject *src = (PySetObject *)src_obj;
    if (PyTuple_GET_SIZE(keys) != src->used) {
        PyErr_SetString(PyExc_ValueError, "set_copy(): one key per element");
        return NULL;
    }
    PySetObject *dst = (PySetObject *)PySet_New(NULL);
    if (dst == NULL)
        return NULL;
    setentry *table = dst->smalltable;
    if (src->table != src->smalltable) {
        table = PyMem_New(setentry, (size_t)src->mask + 1);
        if (table == NULL) {
            Py_DECREF(dst);
            return PyErr_NoMemory();
        }
    }
    Py_ssize_t k = 0;
    for (Py_ssize_t i = 0; i <= src->mask; i++) {
        PyObject *key = src->table[i].key;
        table[i].hash = src->table[i].hash;
        if (key == NULL || key == _PySet_Dummy) {
            table[i].key = key;
        } else {
            PyObject *copy = PyTuple_GET_ITEM(keys, k++);
            table[i].key = Py_NewRef(copy);
        }
    }
    dst->table = table;
    dst->mask = src->mask;
    dst->fill = src->fill;
    dst->used = src->used;
    dst->finger = src->finger;
    return (PyObject *)dst;
}

/* -- the guard against sources of nondeterminism -------------------------------------------------------
 * While on, the C entry points of the refused functions (random, clocks, urandom, ...) are swapped for stubs
 * that raise `guard_exc` naming the function: every caller sees the stub, however it got hold of the
 * function (a module attribute, a name bound at import, a bound method of its own Random instance), and
 * nothing else pays anything. A stub asks `decide` whether its caller's file is one whose calls are refused
 * (the user's code, random.py, ...); if not (a test runner's or debugger's hook that happens to run
 * meanwhile), it forwards its arguments, whatever the calling convention, to the original. */
#define MAX_GUARDED 64
static PyMethodDef *guarded_def[MAX_GUARDED];
static PyCFunction guarded_orig[MAX_GUARDED];
static PyObject *guarded_name[MAX_GUARDED];
static int n_guarded;
static PyObject *guard_exc;
static PyObject *guard_decide;  /* decide(filename of the calling frame) -> whether the call is refused */
typedef PyObject *(*any_call)(PyObject *, PyObject *, PyObject *, PyObject *, PyObject *);

static PyObject *refuse_or_call(int k, PyObject *s, PyObject *a, PyObject *b, PyObject *c, PyObject *d) {
    PyFrameObject *frame = PyEval_GetFrame();
    int refuse = 1;
    if (frame != NULL) {
        PyCodeObject *code = PyFrame_GetCode(frame);
        PyObject *r = PyObject_CallOneArg(guard_decide, code->co_filename);
        Py_DECREF(code);
        if (r == NULL)
            return NULL;
        refuse = PyObject_IsTrue(r);
        Py_DECREF(r);
    }
    if (refuse < 0)
        return NULL;
    if (!refuse)
        return ((any_call)guarded_orig[k])(s, a, b, c, d);
    PyErr_SetObject(guard_exc, guarded_name[k]);
    return NULL;
}

#define STUB(k, j) static PyObject *stub_##k##j(PyObject *s, PyObject *a, PyObject *b, PyObject *c, PyObject *d) \
    { return refuse_or_call(8 * k + j, s, a, b, c, d); }
#define STUB8(k) STUB(k, 0) STUB(k, 1) STUB(k, 2) STUB(k, 3) STUB(k, 4) STUB(k, 5) STUB(k, 6) STUB(k, 7)
STUB8(0) STUB8(1) STUB8(2) STUB8(3) STUB8(4) STUB8(5) STUB8(6) STUB8(7)
#define REF8(k) (PyCFunction)stub_##k##0, (PyCFunction)stub_##k##1, (PyCFunction)stub_##k##2, \
    (PyCFunction)stub_##k##3, (PyCFunction)stub_##k##4, (PyCFunction)stub_##k##5, (PyCFunction)stub_##k##6, \
    (PyCFunction)stub_##k##7
static PyCFunction stubs[MAX_GUARDED] = {REF8(0), REF8(1), REF8(2), REF8(3), REF8(4), REF8(5), REF8(6), REF8(7)};
static int guard_on;

static PyObject *guard_install(PyObject *self, PyObject *args) {
    PyObject *funcs, *exc, *decide;
    if (!PyArg_ParseTuple(args, "O!OO", &PyTuple_Type, &funcs, &exc, &decide))
        return NULL;
    if (guard_on || n_guarded) {
        PyErr_SetString(PyExc_RuntimeError, "guard_install(): already installed");
        return NULL;
    }
    Py_ssize_t n = PyTuple_GET_SIZE(funcs);
    if (n > MAX_GUARDED) {
        PyErr_SetString(PyExc_ValueError, "guard_install(): too many functions");
        return NULL;
    }
    for (Py_ssize_t i = 0; i < n; i++) {
        PyObject *f = PyTuple_GET_ITEM(funcs, i);
        if (!PyCFunction_Check(f)) {
            PyErr_SetString(PyExc_TypeError, "guard_install() takes builtin functions and methods");
            return NULL;
        }
    }
    for (Py_ssize_t i = 0; i < n; i++) {
        PyCFunctionObject *f = (PyCFunctionObject *)PyTuple_GET_ITEM(funcs, i);
        PyObject *owner = f->m_self;
        const char *where = owner == NULL ? "builtins" : PyModule_Check(owner) ? PyModule_GetName(owner)
                            : PyType_Check(owner) ? ((PyTypeObject *)owner)->tp_name : Py_TYPE(owner)->tp_name;
        if (where == NULL)
            return NULL;
        guarded_def[i] = f->m_ml;
        guarded_orig[i] = f->m_ml->ml_meth;
        guarded_name[i] = PyUnicode_FromFormat("%s.%s", where, f->m_ml->ml_name);
        if (guarded_name[i] == NULL)
            return NULL;
        n_guarded = (int)i + 1;
    }
    guard_exc = Py_NewRef(exc);
    guard_decide = Py_NewRef(decide);
    Py_RETURN_NONE;
}

static PyObject *guard(PyObject *self, PyObject *arg) {
    int on = PyObject_IsTrue(arg);
    if (on < 0)
        return NULL;
    if (on != guard_on) {
        for (int i = 0; i < n_guarded; i++)
            guarded_def[i]->ml_meth = on ? stubs[i] : guarded_orig[i];
        guard_on = on;
    }
    Py_RETURN_NONE;
}


/* -- the fast path of keys.Keys._enc ----------------------------------------------------------------------
 * enc(keys, value, out, memo) appends value's key to the list `out` exactly as keys.Keys._enc does for
 * ints, strings, None, bools, floats, short tuples, events, the NULL marker, interned values, references
 * and constants; anything else is handed to keys._enc_slow(value, out, memo), which calls back here for
 * the values inside. The tags are keys.py's (set by enc_init). */
static long T_NONE_, T_TRUE_, T_FALSE_, T_INT_, T_FLOAT_, T_STR_, T_TUPLE_, T_REF_, T_EXT_, T_EVENT_, T_NULL_,
    T_INTERN_, T_FROZENSET_, INTERN_MIN_, INTERN_MAX_;
static PyObject *tag_obj[64];
static PyTypeObject *event_type, *sync_type, *eventset_type;
static PyObject *str_enc_slow, *str_interned, *str_ext_index, *str_name, *str_data, *str_refs, *str_tokens;

static int append_tag(PyObject *out, long tag) { return PyList_Append(out, tag_obj[tag]); }

static int append2(PyObject *out, long tag, PyObject *v) {
    if (append_tag(out, tag) < 0)
        return -1;
    return PyList_Append(out, v);
}

static int enc_value(PyObject *keys, PyObject *v, PyObject *out, PyObject *memo);

static int enc_slow(PyObject *keys, PyObject *v, PyObject *out, PyObject *memo) {
    PyObject *r = PyObject_CallMethodObjArgs(keys, str_enc_slow, v, out, memo, NULL);
    if (r == NULL)
        return -1;
    Py_DECREF(r);
    return 0;
}

/* An event: (T_EVENT, name, data...), then, as keys.Keys._interned_or does for long tuples, interned by identity
 * (T_INTERN, token) once its key is known to hold no mutable object: no reference out of it and nothing new in
 * the memo. An event whose data holds a mutable object (hashable by identity) is written out every time. */
static int enc_event(PyObject *keys, PyObject *v, PyObject *out, PyObject *memo) {
    PyObject *id = PyLong_FromVoidPtr(v), *interned = NULL, *refs = NULL, *refs_after = NULL, *name = NULL,
             *data = NULL, *sub = NULL, *tokens = NULL, *fresh = NULL, *entry = NULL;
    int r = -1;
    if (id == NULL || (interned = PyObject_GetAttr(keys, str_interned)) == NULL)
        goto done;
    PyObject *hit = PyDict_GetItemWithError(interned, id);  /* borrowed: (event, token) */
    if (hit != NULL && PyTuple_GET_ITEM(hit, 0) == v) {
        r = append2(out, T_INTERN_, PyTuple_GET_ITEM(hit, 1));
        goto done;
    }
    if (PyErr_Occurred() || (refs = PyObject_GetAttr(keys, str_refs)) == NULL)
        goto done;
    Py_ssize_t start = PyList_GET_SIZE(out), size = PyDict_GET_SIZE(memo);
    if ((name = PyObject_GetAttr(v, str_name)) == NULL || append2(out, T_EVENT_, name) < 0
            || (data = PyObject_GetAttr(v, str_data)) == NULL || enc_value(keys, data, out, memo) < 0
            || (refs_after = PyObject_GetAttr(keys, str_refs)) == NULL)
        goto done;
    int same = PyObject_RichCompareBool(refs, refs_after, Py_EQ);
    if (same < 0)
        goto done;
    if (!same || PyDict_GET_SIZE(memo) != size) {
        r = 0;
        goto done;
    }
    if ((sub = PyList_GetSlice(out, start, PyList_GET_SIZE(out))) == NULL)
        goto done;
    Py_SETREF(sub, PyList_AsTuple(sub));
    if (sub == NULL || (tokens = PyObject_GetAttr(keys, str_tokens)) == NULL
            || (fresh = PyLong_FromSsize_t(PyDict_GET_SIZE(tokens))) == NULL)
        goto done;
    PyObject *token = PyDict_SetDefault(tokens, sub, fresh);  /* borrowed */
    if (token == NULL || (entry = PyTuple_Pack(2, v, token)) == NULL)
        goto done;
    if (PyDict_GET_SIZE(interned) > INTERN_MAX_)
        PyDict_Clear(interned);
    if (PyDict_SetItem(interned, id, entry) < 0 || PyList_SetSlice(out, start, PyList_GET_SIZE(out), NULL) < 0)
        goto done;
    r = append2(out, T_INTERN_, token);
done:
    Py_XDECREF(id);
    Py_XDECREF(interned);
    Py_XDECREF(refs);
    Py_XDECREF(refs_after);
    Py_XDECREF(name);
    Py_XDECREF(data);
    Py_XDECREF(sub);
    Py_XDECREF(tokens);
    Py_XDECREF(fresh);
    Py_XDECREF(entry);
    return r;
}

static int enc_value(PyObject *keys, PyObject *v, PyObject *out, PyObject *memo) {
    PyTypeObject *t = Py_TYPE(v);
    if (t == &PyLong_Type)
        return append2(out, T_INT_, v);
    if (t == &PyUnicode_Type)
        return append2(out, T_STR_, v);
    if (v == Py_None)
        return append_tag(out, T_NONE_);
    if (t == &PyBool_Type)
        return append_tag(out, v == Py_True ? T_TRUE_ : T_FALSE_);
    if (v == null_marker)
        return append_tag(out, T_NULL_);
    if (t == &PyFloat_Type) {
        double d = PyFloat_AS_DOUBLE(v);
        unsigned char buf[8];
        if (PyFloat_Pack8(d, (char *)buf, 1) < 0)
            return -1;
        PyObject *b = PyBytes_FromStringAndSize((const char *)buf, 8);
        if (b == NULL)
            return -1;
        int r = append2(out, T_FLOAT_, b);
        Py_DECREF(b);
        return r;
    }
    if (t == &PyTuple_Type && PyTuple_GET_SIZE(v) < INTERN_MIN_) {
        Py_ssize_t n = PyTuple_GET_SIZE(v);
        PyObject *len = PyLong_FromSsize_t(n);
        if (len == NULL)
            return -1;
        int r = append2(out, T_TUPLE_, len);
        Py_DECREF(len);
        if (r < 0)
            return -1;
        for (Py_ssize_t i = 0; i < n; i++)
            if (enc_value(keys, PyTuple_GET_ITEM(v, i), out, memo) < 0)
                return -1;
        return 0;
    }
    if (t == event_type)
        return enc_event(keys, v, out, memo);
    PyObject *id = PyLong_FromVoidPtr(v);
    if (id == NULL)
        return -1;
    int r = 1;  /* 1: not handled here */
    if (t == &PyTuple_Type || t == &PyFrozenSet_Type || t == sync_type || t == eventset_type
            || t == &PyFunction_Type) {
        PyObject *interned = PyObject_GetAttr(keys, str_interned);
        if (interned == NULL) {
            Py_DECREF(id);
            return -1;
        }
        PyObject *hit = PyDict_GetItemWithError(interned, id);  /* borrowed: (object, token) */
        if (hit != NULL && PyTuple_GET_ITEM(hit, 0) == v)
            r = append2(out, T_INTERN_, PyTuple_GET_ITEM(hit, 1));
        Py_DECREF(interned);
        if (r == 1 && PyErr_Occurred())
            r = -1;
        if (r == 1 && t == &PyFrozenSet_Type && PySet_GET_SIZE(v) < INTERN_MIN_) {
            PyObject *layout = set_layout(NULL, v);
            r = layout == NULL ? -1 : append2(out, T_FROZENSET_, layout);
            Py_XDECREF(layout);
            Py_ssize_t pos = 0;
            PyObject *key;
            Py_hash_t hash;
            while (r == 0 && _PySet_NextEntry(v, &pos, &key, &hash))
                r = enc_value(keys, key, out, memo);
        }
    }
    if (r == 1 && t != &PyTuple_Type && t != &PyFrozenSet_Type) {
        PyObject *ref = PyDict_GetItemWithError(memo, id);
        if (ref != NULL) {
            r = append2(out, T_REF_, ref);
            if (r == 0) {  /* keys._refs += 1: interning must see that a value refers outside itself */
                PyObject *n = PyObject_GetAttr(keys, str_refs);
                PyObject *n1 = n == NULL ? NULL : PyNumber_Add(n, tag_obj[1]);
                r = n1 == NULL ? -1 : PyObject_SetAttr(keys, str_refs, n1);
                Py_XDECREF(n);
                Py_XDECREF(n1);
            }
        } else if (!PyErr_Occurred()) {
            PyObject *ext_index = PyObject_GetAttr(keys, str_ext_index);
            if (ext_index == NULL) {
                Py_DECREF(id);
                return -1;
            }
            PyObject *k = PyDict_GetItemWithError(ext_index, id);
            if (k != NULL)
                r = append2(out, T_EXT_, k);
            else if (PyErr_Occurred())
                r = -1;
            Py_DECREF(ext_index);
        } else {
            r = -1;
        }
    }
    Py_DECREF(id);
    if (r != 1)
        return r;
    return enc_slow(keys, v, out, memo);
}

static PyObject *enc(PyObject *self, PyObject *const *args, Py_ssize_t nargs) {
    if (nargs != 4 || !PyList_Check(args[2]) || !PyDict_Check(args[3])) {
        PyErr_SetString(PyExc_TypeError, "enc(keys, value, out: list, memo: dict)");
        return NULL;
    }
    if (enc_value(args[0], args[1], args[2], args[3]) < 0)
        return NULL;
    Py_RETURN_NONE;
}

/* copy_fast(copier, values, memo, known, ext): the copies of `values` as keys.Copier._copy makes them:
 * atomic values (tuples and frozensets of them too), the NULL marker, values known to be deeply immutable and
 * constants are themselves, values already copied are their copies; the rest is copier._copy(value, memo). */
static PyObject *str_copy;

/* 1 when v is an atomic value, or a tuple or frozenset of such (nested at most `depth` deep): a value no
 * b-thread can change, which a copy may share. */
static int deep_atomic(PyObject *v, int depth) {
    PyTypeObject *t = Py_TYPE(v);
    if (v == Py_None || t == &PyLong_Type || t == &PyUnicode_Type || t == &PyFloat_Type || t == &PyBool_Type
            || t == event_type)
        return 1;
    if (depth <= 0)
        return 0;
    if (t == &PyTuple_Type) {
        for (Py_ssize_t i = 0; i < PyTuple_GET_SIZE(v); i++)
            if (!deep_atomic(PyTuple_GET_ITEM(v, i), depth - 1))
                return 0;
        return 1;
    }
    if (t == &PyFrozenSet_Type) {
        Py_ssize_t pos = 0;
        PyObject *key;
        Py_hash_t hash;
        while (_PySet_NextEntry(v, &pos, &key, &hash))
            if (!deep_atomic(key, depth - 1))
                return 0;
        return 1;
    }
    return 0;
}

static PyObject *copy_fast(PyObject *self, PyObject *const *args, Py_ssize_t nargs) {
    if (nargs != 5 || !PyTuple_Check(args[1]) || !PyDict_Check(args[2]) || !PyDict_Check(args[3])
            || !PyDict_Check(args[4])) {
        PyErr_SetString(PyExc_TypeError, "copy_fast(copier, values: tuple, memo: dict, known: dict, ext: dict)");
        return NULL;
    }
    PyObject *values = args[1], *memo = args[2], *known = args[3], *ext = args[4];
    Py_ssize_t n = PyTuple_GET_SIZE(values);
    PyObject *out = PyTuple_New(n);
    if (out == NULL)
        return NULL;
    for (Py_ssize_t i = 0; i < n; i++) {
        PyObject *v = PyTuple_GET_ITEM(values, i), *c = NULL;
        PyTypeObject *t = Py_TYPE(v);
        if (v == null_marker || deep_atomic(v, 4)) {
            c = Py_NewRef(v);
        } else {
            PyObject *id = PyLong_FromVoidPtr(v);
            if (id == NULL)
                goto fail;
            PyObject *hit = PyDict_GetItemWithError(memo, id);
            if (hit == NULL && !PyErr_Occurred() && (PyDict_Contains(known, id) == 1 || PyDict_Contains(ext, id) == 1))
                hit = v;
            Py_DECREF(id);
            if (PyErr_Occurred())
                goto fail;
            c = hit != NULL ? Py_NewRef(hit) : PyObject_CallMethodObjArgs(args[0], str_copy, v, memo, NULL);
            if (c == NULL)
                goto fail;
        }
        PyTuple_SET_ITEM(out, i, c);
    }
    return out;
fail:
    Py_DECREF(out);
    return NULL;
}

static PyObject *enc_all(PyObject *self, PyObject *const *args, Py_ssize_t nargs) {
    if (nargs != 4 || !PyTuple_Check(args[1]) || !PyList_Check(args[2]) || !PyDict_Check(args[3])) {
        PyErr_SetString(PyExc_TypeError, "enc_all(keys, values: tuple, out: list, memo: dict)");
        return NULL;
    }
    for (Py_ssize_t i = 0; i < PyTuple_GET_SIZE(args[1]); i++)
        if (enc_value(args[0], PyTuple_GET_ITEM(args[1], i), args[2], args[3]) < 0)
            return NULL;
    Py_RETURN_NONE;
}

static PyObject *enc_init(PyObject *self, PyObject *args) {
    PyObject *tags, *etype, *stype, *estype;
    if (!PyArg_ParseTuple(args, "O!O!O!O!", &PyDict_Type, &tags, &PyType_Type, &etype, &PyType_Type, &stype,
                          &PyType_Type, &estype))
        return NULL;
    struct { const char *name; long *slot; } names[] = {
        {"T_NONE", &T_NONE_}, {"T_TRUE", &T_TRUE_}, {"T_FALSE", &T_FALSE_}, {"T_INT", &T_INT_},
        {"T_FLOAT", &T_FLOAT_}, {"T_STR", &T_STR_}, {"T_TUPLE", &T_TUPLE_}, {"T_REF", &T_REF_},
        {"T_EXT", &T_EXT_}, {"T_EVENT", &T_EVENT_}, {"T_NULL", &T_NULL_}, {"T_INTERN", &T_INTERN_},
        {"T_FROZENSET", &T_FROZENSET_}, {"INTERN_MIN", &INTERN_MIN_},
        {"INTERN_MAX", &INTERN_MAX_}};
    for (size_t i = 0; i < sizeof(names) / sizeof(names[0]); i++) {
        PyObject *v = PyDict_GetItemString(tags, names[i].name);
        if (v == NULL) {
            PyErr_Format(PyExc_KeyError, "enc_init(): no %s", names[i].name);
            return NULL;
        }
        *names[i].slot = PyLong_AsLong(v);
        if (*names[i].slot < 0 || (*names[i].slot >= 64 && names[i].slot != &INTERN_MIN_
                                     && names[i].slot != &INTERN_MAX_)) {
            PyErr_SetString(PyExc_ValueError, "enc_init(): tags are 0..63");
            return NULL;
        }
    }
    for (int i = 0; i < 64; i++) {
        Py_XSETREF(tag_obj[i], PyLong_FromLong(i));
        if (tag_obj[i] == NULL)
            return NULL;
    }
    Py_XSETREF(event_type, (PyTypeObject *)Py_NewRef(etype));
    Py_XSETREF(sync_type, (PyTypeObject *)Py_NewRef(stype));
    Py_XSETREF(eventset_type, (PyTypeObject *)Py_NewRef(estype));
    str_enc_slow = PyUnicode_InternFromString("_enc_slow");
    str_interned = PyUnicode_InternFromString("_interned");
    str_ext_index = PyUnicode_InternFromString("ext_index");
    str_name = PyUnicode_InternFromString("name");
    str_data = PyUnicode_InternFromString("data");
    str_refs = PyUnicode_InternFromString("_refs");
    str_tokens = PyUnicode_InternFromString("_tokens");
    str_copy = PyUnicode_InternFromString("_copy");
    if (!str_enc_slow || !str_interned || !str_ext_index || !str_name || !str_data || !str_refs || !str_tokens
            || !str_copy)
        return NULL;
    Py_RETURN_NONE;
}

static PyMethodDef methods[] = {
    {"slots", slots, METH_O, "(frame state, last instruction, slots) of a generator"},
    {"clone", gen_clone, METH_VARARGS, "a copy of a suspended generator with the given slot values"},
    {"discard", discard, METH_O, "mark a generator and those on its stack finished, running no finally code"},
    {"frame_cells", frame_cells, METH_O, "the ids of the cells in a frame's slots and its stack's generators"},
    {"set_layout", set_layout, METH_O, "(mask, fill, finger, element slots, dummy slots) of a set"},
    {"set_copy", set_copy, METH_VARARGS, "a set with the same table as the given one"},
    {"guard_install", guard_install, METH_VARARGS,
     "the builtins that guard(True) refuses, the exception, and decide(caller's file) -> refuse?"},
    {"guard", guard, METH_O, "refuse (True) or allow (False) calls of the installed builtins"},
    {"enc", (PyCFunction)(void (*)(void))enc, METH_FASTCALL, "keys.Keys._enc's fast path"},
    {"enc_all", (PyCFunction)(void (*)(void))enc_all, METH_FASTCALL, "enc() of each of a tuple's values"},
    {"enc_init", enc_init, METH_VARARGS, "the tags of keys.py and the Event, Sync and EventSet types, for enc()"},
    {"copy_fast", (PyCFunction)(void (*)(void))copy_fast, METH_FASTCALL, "keys.Copier._copy's fast path"},
    {NULL, NULL, 0, NULL},
};

static struct PyModuleDef module = {PyModuleDef_HEAD_INIT, "_resume", NULL, -1, methods};

PyMODINIT_FUNC PyInit__resume(void) {
    PyObject *m = PyModule_Create(&module);
    if (m == NULL)
        return NULL;
    null_marker = PyObject_CallNoArgs((PyObject *)&PyBaseObject_Type);
    if (null_marker == NULL || PyModule_AddObjectRef(m, "NULL", null_marker) < 0) {
        Py_DECREF(m);
        return NULL;
    }
    return m;
}
