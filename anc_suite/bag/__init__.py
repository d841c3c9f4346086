"""Bags: crash-safe segmented writing (:mod:`~anc_suite.bag.writer`) and reading into sample
series (:mod:`~anc_suite.bag.reader`), both without rclpy; ``anc bag`` (:mod:`~anc_suite.bag.analysis`)
and its plots (:mod:`~anc_suite.bag.plots`, which loads matplotlib) build on them.

The names of the writer and the reader are available from this package.
"""
from anc_suite.bag.reader import *  # noqa: F401,F403
from anc_suite.bag.reader import __all__ as _reader_all
from anc_suite.bag.writer import *  # noqa: F401,F403
from anc_suite.bag.writer import __all__ as _writer_all

__all__ = [*_writer_all, *_reader_all]
