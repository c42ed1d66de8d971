"""Tic-tac-toe as b-threads: the rules (a square is taken once, turns alternate, the game ends at a win or
a full board), two players that may play any free square, and referees that assert the rules on every
move (one small b-thread per rule). Every game is explored: no assertion fails, and no deadlock (every
game ends with a result)."""

from itertools import product

from bpverify import BProgram, Event, EventSet, bthread, sync

EXPECT = "verified"
CELLS = tuple(product(range(3), range(3)))
LINES = tuple([tuple((r, c) for c in range(3)) for r in range(3)]
              + [tuple((r, c) for r in range(3)) for c in range(3)]
              + [((0, 0), (1, 1), (2, 2)), ((0, 2), (1, 1), (2, 0))])
END = [Event("win", ("X",)), Event("win", ("O",)), Event("draw")]
MOVES = EventSet(lambda e: e.name in ("X", "O"), "moves")


def move(player: str, cell: tuple[int, int]) -> Event:
    return Event(player, cell)


@bthread
def square_taken(cell: tuple[int, int]):
    """Once a square is played, nobody plays it again."""
    yield sync(wait_for=[move("X", cell), move("O", cell)])
    yield sync(block=[move("X", cell), move("O", cell)])


@bthread
def turns():
    """X starts; players alternate."""
    x_moves = EventSet(lambda e: e.name == "X", "X-moves")
    o_moves = EventSet(lambda e: e.name == "O", "O-moves")
    while True:
        yield sync(wait_for=x_moves, block=o_moves)
        yield sync(wait_for=o_moves, block=x_moves)


@bthread
def player(name: str):
    """Plays any square the rules allow, until the game ends."""
    while (yield sync(request=[move(name, c) for c in CELLS], wait_for=END)) not in END:
        pass


@bthread
def detect_win(name: str, line: tuple):
    """Three of a player's marks on a line: the player wins, and nothing else may happen first."""
    for _ in range(3):
        if (yield sync(wait_for=[move(name, c) for c in line] + END)) in END:
            return
    yield sync(request=Event("win", (name,)), block=MOVES | EventSet(lambda e: e.name == "draw", "draw"),
               wait_for=END)


@bthread
def detect_draw():
    """Nine moves without a win: a draw."""
    for _ in range(9):
        if (yield sync(wait_for=MOVES | EventSet(lambda e: e in END, "end"))) in END:
            return
    yield sync(request=END[2], wait_for=END)


@bthread
def game_over():
    """After a result, no more moves."""
    yield sync(wait_for=END)
    yield sync(block=MOVES | EventSet(lambda e: e in END, "end"))


@bthread
def played_once(cell: tuple[int, int]):
    """Referee: a square is played at most once."""
    yield sync(wait_for=[move("X", cell), move("O", cell)])
    yield sync(wait_for=[move("X", cell), move("O", cell)])
    assert False, f"square {cell} played twice"


@bthread
def alternation():
    """Referee: X and O strictly alternate, and nobody moves after the result."""
    last = "O"
    while True:
        e = yield sync(wait_for=MOVES | EventSet(lambda e: e in END, "end"))
        if e in END:
            break
        assert e.name != last, f"{e.name} moved twice in a row"
        last = e.name
        del e
    del e, last
    yield sync(wait_for=MOVES)
    assert False, "a move after the end of the game"


def model() -> BProgram:
    bts = [square_taken(c) for c in CELLS] + [played_once(c) for c in CELLS]
    bts += [turns(), player("X"), player("O"), detect_draw(), game_over(), alternation()]
    bts += [detect_win(p, line) for p in ("X", "O") for line in LINES]
    return BProgram(bts, name="tictactoe")
