"""The one rule for which slots stand for an object: present, and not the background."""
import numpy as np

from ha_msgs_py.entities import BACKGROUND, MIN_TOKENS, Entities, object_slots


def _entities(masses, n=16):
    attn = np.zeros((len(masses), n), np.float32)
    for k, m in enumerate(masses):
        attn[k, 0] = min(m, 1.0)
        attn[k, 1: 1 + int(max(m - 1.0, 0.0))] = 1.0
    return Entities(np.zeros((len(masses), 2)), np.zeros((len(masses), 1)), attn)


def test_a_slot_holds_an_object_between_the_empty_and_the_background_masses():
    # 0.05 tokens: empty; 0.1: present; 8 of 16 tokens: half the image, still an object; 9: more
    # than half, the background
    ent = _entities([0.05, MIN_TOKENS, 2.0, 16 * BACKGROUND, 9.0])
    assert ent.holds_object().tolist() == [False, True, True, True, False]
    assert ent.holds_object(min_tokens=0.01).tolist() == [True, True, True, True, False]
    assert ent.holds_object(background=0.6).tolist() == [False, True, True, True, True]
    assert np.array_equal(ent.holds_object(), ent.present() & (ent.mass() <= 0.5 * 16))


def test_object_slots_takes_any_batch_of_attention_masks():
    ent = _entities([0.05, 2.0, 9.0])
    batch = np.stack([ent.attn, ent.attn[::-1]])  # [2, K, N]
    assert object_slots(batch).tolist() == [[False, True, False], [False, True, False]]
