"""bpverify: a model checker and runtime for behavioral programming, built for UAV navigation."""

from .bthreads import BProgram, BThreadSpec, Memo, Sync, assert_that, bthread, sync
from .errors import BPError, CompileError, InvalidArgument, KernelError, ModelError
from .events import All, Event, EventSet, Nothing

__all__ = ["All", "BPError", "BProgram", "BThreadSpec", "CompileError", "Event", "EventSet", "InvalidArgument",
           "KernelError", "Memo", "ModelError", "Nothing", "Sync", "assert_that", "bthread", "sync"]
__version__ = "0.1.0"
