"""The deadlock-free table, with a philosopher *hot* while it holds one fork and waits for the other.

No fairness is assumed (docs/SEMANTICS.md): the neighbours can eat forever while one philosopher waits, so this
is a hot cycle — starvation. It is why the other philosopher models are not hot: deadlock freedom holds
for every event selection; freedom from starvation needs a fair scheduler, which BP does not assume."""

from dining import table

from bpverify import BProgram

EXPECT = ["hot-cycle"]


def model(n: int = 3) -> BProgram:
    return table(n, fixed=True, hungry_is_hot=True)
