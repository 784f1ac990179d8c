"""generate(): its argument checks, shard count, image size and progress bar (tqdm on stderr)."""
import pytest

from ha_sim_bridge.dataset import DatasetError, generate

ARGS = {"num_objects": 2, "episode_length": 2, "image_size": 16}


@pytest.mark.parametrize("bad, line", [
    ({"episodes": 0}, "episodes must be an integer in [1, 1000000000], got 0"),
    ({"episodes": 10**30}, "episodes must be an integer in [1, 1000000000], got 1" + "0" * 30),
    ({"episode_length": 1}, "episode_length must be an integer in [2, 10000], got 1"),
    ({"shard_size": 0}, "shard_size must be an integer in [1, 1000000], got 0"),
    ({"seed": -1}, "seed must be an integer in [0, 9223372036854775807], got -1"),
    ({"image_size": 0}, "image_size must be an integer in [1, 4096], got 0"),
    ({"episodes": 10**6}, "1000000 episodes in shards of 1 make 1000000 shards, more than 100000; "
                          "raise shard_size"),
])
def test_bad_sizes_are_refused_by_name_and_leave_nothing_behind(tmp_path, bad, line):
    kw = {"episodes": 2, "shard_size": 1, **ARGS} | bad
    with pytest.raises(DatasetError) as err:
        generate("block-rearrange", tmp_path / "d", progress=False, **kw)
    assert str(err.value) == line
    assert not (tmp_path / "d").exists()


def test_the_smallest_dataset_and_an_uneven_last_shard(tmp_path):
    one = generate("block-rearrange", tmp_path / "one", episodes=1, shard_size=1, progress=False,
                   **ARGS).load()
    assert one["images"].shape == (1, 2, 16, 16, 3)
    three = generate("block-rearrange", tmp_path / "three", episodes=3, shard_size=2,
                     progress=False, **ARGS)
    assert (sorted(p.name for p in (tmp_path / "three").glob("shard-*.h5"))
            == ["shard-00000.h5", "shard-00001.h5"])
    assert three.load()["actions"].shape == (3, 1, 6)


def test_the_progress_bar_counts_episodes_and_starts_at_what_a_resume_finds(tmp_path, capsys):
    generate("block-rearrange", tmp_path, episodes=2, shard_size=1, progress=True, **ARGS)
    err = capsys.readouterr().err
    assert "data block-rearrange" in err and "2/2" in err and "ep/s]" in err
    (tmp_path / "shard-00001.h5").unlink()  # as if killed after shard 0
    generate("block-rearrange", tmp_path, episodes=2, shard_size=1, progress=True, **ARGS)
    err = capsys.readouterr().err
    assert "1/2" in err and "2/2" in err and "0/2" not in err  # resumes at the episodes on disk
    generate("block-rearrange", tmp_path / "quiet", episodes=1, shard_size=1, progress=False,
             **ARGS)
    assert capsys.readouterr().err == ""
