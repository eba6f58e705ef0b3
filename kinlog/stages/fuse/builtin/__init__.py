"""The built-in fusion methods, one module each, in the order the registry lists them.

A built-in method is one module here plus its line in ``BUILTIN``; a method from elsewhere
(a plug-in, a test) calls :func:`kinlog.stages.fuse.registry.register` instead.
"""

from __future__ import annotations

from kinlog.stages.fuse.builtin.average import Average
from kinlog.stages.fuse.builtin.awf_paper import AwfPaper
from kinlog.stages.fuse.builtin.confidence import Confidence
from kinlog.stages.fuse.builtin.kalman import Kalman
from kinlog.stages.fuse.builtin.pairwise import Pairwise
from kinlog.stages.fuse.builtin.single import Single
from kinlog.stages.fuse.registry import FusionMethod

BUILTIN: tuple[tuple[str, FusionMethod], ...] = (
    ("single", Single()),
    ("average", Average()),
    ("awf-paper", AwfPaper()),
    ("confidence", Confidence()),
    ("kalman", Kalman()),
    ("pairwise-variance", Pairwise()),
)
