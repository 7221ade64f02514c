"""``lgtc.threads.set_threads`` bounds torch's pool and the BLAS pools of numpy and scipy."""

from __future__ import annotations

import pytest
import torch
from threadpoolctl import threadpool_info, threadpool_limits

from lgtc.threads import set_threads


def test_set_threads_bounds_torch_and_blas() -> None:
    before_torch = torch.get_num_threads()
    before = {p["filepath"]: p["num_threads"] for p in threadpool_info()}
    try:
        set_threads(1)
        assert torch.get_num_threads() == 1
        pools = threadpool_info()
        blas = [p for p in pools if p["user_api"] == "blas"]
        assert blas, "numpy / scipy loaded no BLAS library that threadpoolctl can see"
        assert all(p["num_threads"] == 1 for p in pools), pools
    finally:
        torch.set_num_threads(before_torch)
        for p in threadpool_info():
            threadpool_limits(limits=before.get(p["filepath"], p["num_threads"]),
                              user_api=p["user_api"])  # fmt: skip


@pytest.mark.parametrize("bad", [0, -1, 1.5, True, "2"])
def test_set_threads_refuses_bad_counts(bad) -> None:
    with pytest.raises(ValueError, match=r"threads=.*accepted values are integers >= 1"):
        set_threads(bad)
