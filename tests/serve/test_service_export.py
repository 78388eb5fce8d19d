"""`Service.export` without a trained run: a format the motion's skeleton cannot be written in is
a 404 naming the format and the reason (the message of `export`)."""

from __future__ import annotations

from types import SimpleNamespace

import numpy as np
import pytest

from tcat2m_jax.config import load_config
from tcat2m_jax.pipeline import Motions
from tcat2m_jax.serve.service import Service
from tcat2m_jax.serve.validation import RequestError


def test_smpl_of_a_kit_motion_is_a_404_naming_the_reason():
    data = load_config("kit").data
    service = Service(SimpleNamespace(config=SimpleNamespace(data=data)))
    assert "smpl.npz" not in service.info_formats()
    frames = 24
    motions = Motions(texts=["a person walks"], lengths=np.array([frames]),
                      features=np.zeros((1, frames, data.feature_dim), np.float32),
                      joints=np.zeros((1, frames, data.joints_num, 3), np.float32),
                      codes=np.zeros((1, frames // 4, 1), np.int32), fps=data.fps,
                      skeleton="kit")
    motion_id = service._keep(motions, "a person walks")
    with pytest.raises(RequestError) as err:
        service.export(motion_id, 0, "smpl.npz")
    assert err.value.status == 404
    assert "format smpl.npz: export smpl/mesh: needs HumanML3D (SMPL) joints" in str(err.value)
