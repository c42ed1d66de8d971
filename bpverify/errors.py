"""One error base class: every problem a user can fix is a `BPError` naming the file, b-thread or line."""

__all__ = ["BPError", "ModelError", "CompileError", "CompileTimeout", "KernelError", "InvalidArgument"]


class BPError(Exception):
    """Base of every error bpverify reports to the user (the CLI turns it into exit code 2)."""


class InvalidArgument(BPError, TypeError):
    """A public function was called with an argument it cannot take."""


class ModelError(BPError, ValueError):
    """A model file (Python or JSON) is malformed."""


class CompileError(BPError):
    """A b-thread cannot be compiled to an LTS (a refusal of docs/COMPILER.md, a limit, an exception)."""


class CompileTimeout(CompileError):
    """The deadline passed while compiling (a limit met while compiling: verdict error, never verified)."""


class KernelError(BPError):
    """The trusted kernel rejected evidence produced by an engine: an internal error, never a verdict."""
