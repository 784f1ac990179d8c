"""The env fixture of the env tests: each module names its env once, as ``ENV`` (a callable)."""
import pytest


@pytest.fixture
def env(request):
    """``request.module.ENV()``, reset with ``ENV_RESET_SEED`` when the module sets one; closed
    after the test."""
    made = request.module.ENV()
    seed = getattr(request.module, "ENV_RESET_SEED", None)
    if seed is not None:
        made.reset(seed=seed)
    yield made
    made.close()
