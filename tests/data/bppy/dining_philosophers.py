# From BPpy 1.0.4, examples/dining_philosophers_verification.py (https://github.com/bThink-BGU/BPpy,
# MIT License, Copyright (c) 2020 Tom Yaacov: LICENSE beside this file). The b-threads and the two
# init functions are verbatim; the SymbolicBProgramVerifier runs (they need PyNuSMV) are removed and
# model() is added to choose between the two programs with -p fixed=true.
import bppy as bp

# define the number of philosophers
PHILOSOPHER_COUNT = 3

# define the event sets
any_take = dict(
    [(i, [bp.BEvent(f"T{i}R"), bp.BEvent(f"T{(i + 1) % PHILOSOPHER_COUNT}L")]) for i in range(PHILOSOPHER_COUNT)])
any_put = dict(
    [(i, [bp.BEvent(f"P{i}R"), bp.BEvent(f"P{(i + 1) % PHILOSOPHER_COUNT}L")]) for i in range(PHILOSOPHER_COUNT)])
any_take_semaphore = bp.EventSet(lambda e: e.name.startswith("TS"))
any_release_semaphore = bp.EventSet(lambda e: e.name.startswith("RS"))
all_events = [bp.BEvent(f"T{i}R") for i in range(PHILOSOPHER_COUNT)] + \
             [bp.BEvent(f"T{i}L") for i in range(PHILOSOPHER_COUNT)] + \
             [bp.BEvent(f"P{i}R") for i in range(PHILOSOPHER_COUNT)] + \
             [bp.BEvent(f"P{i}L") for i in range(PHILOSOPHER_COUNT)] + \
             [bp.BEvent(f"TS{i}") for i in range(PHILOSOPHER_COUNT)] + \
             [bp.BEvent(f"RS{i}") for i in range(PHILOSOPHER_COUNT)]


# define the behavior of a philosopher
@bp.thread
def philosopher(i):
    while True:
        for j in range(2):
            yield bp.sync(request=[bp.BEvent(f"T{i}R"), bp.BEvent(f"T{i}L")])
        for j in range(2):
            yield bp.sync(request=[bp.BEvent(f"P{i}R"), bp.BEvent(f"P{i}L")])


# define the behavior of a fork
@bp.thread
def fork(i):
    while True:
        e, cannot_put = None, None
        e = yield bp.sync(waitFor=any_take[i], block=any_put[i])
        cannot_put = bp.BEvent(f"P{(i + 1) % PHILOSOPHER_COUNT}L") if e.name.endswith("R") else bp.BEvent(f"P{i}R")
        yield bp.sync(waitFor=any_put[i], block=any_take[i] + [cannot_put])


def init_bprogram():  # function to initialize the b-program with the defined b-threads
    bthreads = [philosopher(i) for i in range(PHILOSOPHER_COUNT)] + [fork(i) for i in range(PHILOSOPHER_COUNT)]
    return bp.BProgram(bthreads=bthreads,
                       event_selection_strategy=bp.SimpleEventSelectionStrategy(),
                       listener=bp.PrintBProgramRunnerListener())  # unnecessary here, as SymbolicBProgramVerifier us SimpleEventSelectionStrategy always.


# introduce semaphores to fix the classic problem
@bp.thread
def semaphore():
    while True:
        yield bp.sync(waitFor=any_take_semaphore)
        yield bp.sync(waitFor=any_release_semaphore, block=any_take_semaphore)


@bp.thread
def take_semaphore(i):
    while True:
        yield bp.sync(request=bp.BEvent(f"TS{i}"), block=[bp.BEvent(f"T{i}R"), bp.BEvent(f"T{i}L")])
        for j in range(2):
            yield bp.sync(waitFor=[bp.BEvent(f"T{i}R"), bp.BEvent(f"T{i}L")])
        yield bp.sync(request=bp.BEvent(f"RS{i}"), block=[bp.BEvent(f"P{i}R"), bp.BEvent(f"P{i}L")])
        for j in range(2):
            yield bp.sync(waitFor=[bp.BEvent(f"P{i}R"), bp.BEvent(f"P{i}L")])


def init_fixed_bprogram():  # initialize the fixed b-program with semaphores and the defined b-threads
    bthreads = [philosopher(i) for i in range(PHILOSOPHER_COUNT)] + [fork(i) for i in range(PHILOSOPHER_COUNT)] + [
        semaphore()] + [take_semaphore(i) for i in range(PHILOSOPHER_COUNT)]
    return bp.BProgram(bthreads=bthreads,
                       event_selection_strategy=bp.SimpleEventSelectionStrategy(),
                       listener=bp.PrintBProgramRunnerListener())


def model(fixed: bool = False):
    return init_fixed_bprogram() if fixed else init_bprogram()
