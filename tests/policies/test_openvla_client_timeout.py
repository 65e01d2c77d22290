"""The OpenVLA client's per-request timeout is capped by the retry budget."""

from __future__ import annotations

import time

import numpy as np
import pytest

from recovlm.policies.openvla_client import OpenVLAClient
from recovlm.vlm.base import VLMError
from recovlm.vlm.retry import RetryPolicy
from tests.conftest_servers import Reply


def test_retry_budget_caps_the_request_timeout(openvla_server):
    waits: list[float] = []
    policy = RetryPolicy(max_attempts=6, max_total_s=0.8, base_delay_s=0.01, max_delay_s=0.01,
                         sleep=waits.append)
    c = OpenVLAClient(openvla_server.url, retry=policy, timeout=3.0)
    openvla_server.push(Reply(delay_s=5.0))
    image = np.zeros((32, 32, 3), np.uint8)
    t0 = time.monotonic()
    with pytest.raises(VLMError, match="budget"):
        c.act(image, "go")
    assert time.monotonic() - t0 < 1.8
    assert len(openvla_server.requests) == 1
    c.close()
