"""STATUSTEXT chunks joined (autopilot/wire/statustext.py): the chunks ``StatusTexts`` makes come back whole."""

from __future__ import annotations

from autopilot.wire.statustext import STATUSTEXT_CHUNK, StatusTextJoiner, StatusTexts


def _chunks(text: str) -> list:
    return StatusTexts().messages(6, text)


def test_two_senders_interleaved_long_texts_come_back_whole_each_once():
    a, b = "A" * 120 + " end of a", "B" * 60 + " end of b"
    ma, mb = _chunks(a), _chunks(b)
    assert len(ma) == 3 and len(mb) == 2  # 129 and 69 characters in 50-character chunks
    joiner, out = StatusTextJoiner(), []
    for sender, m in (((1, 1), ma[0]), ((2, 1), mb[0]), ((1, 1), ma[1]), ((2, 1), mb[1]), ((1, 1), ma[2])):
        chunk = m.text if isinstance(m.text, str) else bytes(m.text).decode("ascii")
        text = joiner.feed(sender, m.id, m.chunk_seq, chunk)
        if text is not None:
            out.append(text)
    assert out == [b, a]


def test_a_text_of_id_zero_is_whole_and_a_lost_end_chunk_holds_nothing_back_for_ever():
    joiner = StatusTextJoiner()
    assert joiner.feed((1, 1), 0, 0, "short") == "short"
    full = "x" * STATUSTEXT_CHUNK
    got = [joiner.feed((1, 1), 9, k, full) for k in range(StatusTextJoiner.MAX_CHUNKS)]
    assert got[:-1] == [None] * (StatusTextJoiner.MAX_CHUNKS - 1)
    assert got[-1] == full * StatusTextJoiner.MAX_CHUNKS


def test_ids_a_sender_invents_are_bounded():
    joiner = StatusTextJoiner()
    for text_id in range(1, 1000):
        assert joiner.feed((1, 1), text_id, 0, "y" * STATUSTEXT_CHUNK) is None
    assert len(joiner._parts) <= StatusTextJoiner.MAX_PENDING
