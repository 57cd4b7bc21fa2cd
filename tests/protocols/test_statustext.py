"""STATUSTEXT chunks (MAVLink 2 id/chunk_seq): split and joined back, any text, any loss."""

from hypothesis import given
from hypothesis import strategies as st

from geol1.protocols.statustext import CHUNK, Joiner, chunks

ascii_text = st.text(alphabet=st.characters(min_codepoint=32, max_codepoint=126), max_size=400)


@given(ascii_text, st.integers(1, 0xFFFF))
def test_split_then_join_is_the_text(text, msg_id):
    parts = chunks(text, msg_id)
    assert all(len(b) <= CHUNK for b, _, _ in parts)
    assert [q for _, _, q in parts] == list(range(len(parts)))
    if len(text) <= CHUNK:
        assert parts == [(text.encode(), 0, 0)]  # as before: one message, id 0
    else:
        assert {i for _, i, _ in parts} == {msg_id} and len(parts[-1][0]) < CHUNK  # a short last chunk ends it
    j = Joiner()
    outs = [j.add(1.5, 2, b.decode(), i, q) for b, i, q in parts]
    assert outs[:-1] == [None] * (len(parts) - 1) and outs[-1] == (1.5, 2, text)


def test_exactly_two_chunks_long_gets_an_empty_terminator():
    parts = chunks("x" * 100, 7)
    assert [len(b) for b, _, _ in parts] == [50, 50, 0]


def test_a_lost_middle_chunk_is_marked_and_interleaved_texts_join_apart():
    a, b = chunks("a" * 120, 1), chunks("b" * 60, 2)
    j = Joiner()
    got = [j.add(0.0, 6, p.decode(), i, q) for p, i, q in (a[0], b[0], b[1], a[2])]  # a[1] lost
    assert got[:2] == [None, None] and got[2] == (0.0, 6, "b" * 60) and got[3] == (0.0, 6, "a" * 50 + "[...]" + "a" * 20)
