"""Keep one Python thread state for each of MAVSDK's callback threads (round 5 of the 250 Hz
CPU budget, docs/flying.md "Round 5: the callback thread's thread state").

MAVSDK 4.x runs every subscription callback on threads of its own (C++ ``std::thread``:
not created by Python). The binding's callbacks are ctypes ``CFUNCTYPE`` thunks, and a
ctypes thunk called on such a *foreign* thread brackets the Python call with
``PyGILState_Ensure`` / ``PyGILState_Release``. When the thread has no Python thread state,
Ensure creates one and the matching Release destroys it: per callback a ``PyThreadState``
allocated and freed, its 16 KiB frame stack ``mmap``-ed and ``munmap``-ed, and a ``gettid``.
In a 250 Hz flight that is ~390 of each per second (``strace -f -c`` of the app), and every
``munmap`` of a multi-threaded process flushes the other cores' TLBs by an inter-processor
interrupt - on a VM or a Raspberry Pi a cost on the *control loop's* core too. CPython
documents the pattern and its remedy (python/cpython#146219, the "Non-Python created
threads" section of the C-API docs, PR #146221): keep an outer ``PyGILState_Ensure``
outstanding for the thread's lifetime, so the nested Ensure/Release pairs never drop the
state's counter to zero and the state (and its frame stack) stays.

:func:`pin_this_thread` does that from inside a callback - the GIL is held there, so the
extra Ensure only raises the counter - once per foreign thread, and never on a thread
Python created (those own their state anyway). :meth:`TelemetryCache._touch`, which every
telemetry callback calls first, calls it every time; on a kept thread that is one
``threading.local`` attribute read.

The state lives until the interpreter ends (CPython frees every thread state of the
interpreter at finalisation). MAVSDK's threads end when ``Mavsdk.destroy`` joins them; a
pinned state of an ended thread is a few hundred bytes, kept, one per MAVSDK instance.
"""

from __future__ import annotations

import ctypes
import threading

__all__ = ["pin_this_thread", "pinned_threads", "is_python_thread"]

_mark = threading.local()           # lives in each thread's state: set once that state is kept
_lock = threading.Lock()
_pinned_foreign: set[int] = set()   # idents of the foreign threads pinned (tests, reports)
_ensure = ctypes.pythonapi.PyGILState_Ensure
_ensure.restype = ctypes.c_int
_ensure.argtypes = []


def is_python_thread(ident: int) -> bool:
    """True when ``ident`` is a thread Python started (``threading``, the main thread): it
    has its own thread state for its lifetime."""
    return any(t.ident == ident and not isinstance(t, threading._DummyThread)
               for t in threading.enumerate())


def pin_this_thread() -> bool:
    """Keep the calling thread's Python thread state alive (module docstring); True when
    this call pinned it. Idempotent; a Python-created thread is left as it is (False). Call
    it only with the GIL held (from Python code: always).

    Whether this thread is pinned is read from a ``threading.local`` - kept in the thread
    state itself - not from the thread's ident: a thread of a later MAVSDK instance often
    gets the ident of an ended one (pthread idents are reused), and an ident-keyed record
    would leave it unpinned (seen in the suite: a test's second link)."""
    if getattr(_mark, "kept", False):
        return False
    with _lock:
        _mark.kept = True               # (on a foreign thread kept by the Ensure below)
        ident = threading.get_ident()
        if is_python_thread(ident):
            return False
        _ensure()             # the outer Ensure: never released (the thread keeps its state)
        _pinned_foreign.add(ident)
        return True


def pinned_threads() -> frozenset[int]:
    """The idents of the foreign threads pinned so far. An ident may since belong to another
    thread (pthread idents are reused once a thread ends): compare records, not membership."""
    return frozenset(_pinned_foreign)
