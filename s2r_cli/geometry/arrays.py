"""The array type every module uses: ``F64``, a float64 ndarray of any shape (poses, joint
vectors, paths). One definition, so that its meaning cannot drift between stages."""

from __future__ import annotations

from typing import TypeAlias

import numpy as np
from numpy.typing import NDArray

F64: TypeAlias = NDArray[np.float64]
