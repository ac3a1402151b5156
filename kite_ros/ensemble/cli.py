"""``kite-analyze ensemble``: load the spec, fly it where asked, write the outputs.

Every failure the user can fix (a bad spec, no scheduler, workers of another version or
without the kernel asked for, a ``--workers`` count below one) is raised as
:class:`~kite_ros.ensemble.checks.EnsembleError`, which the command prints as one line and
exits with status 2.
"""

from __future__ import annotations

import logging
from pathlib import Path

from kite_ros.ensemble.checks import EnsembleError, kernel_name
from kite_ros.ensemble.spec import SpecError, load_spec

__all__ = ["run_ensemble"]


def run_ensemble(spec_path: str, out: Path, scheduler: str | None, workers: int | None,
                 progress: bool, kernel: str | None = None) -> list[Path]:
    """Run the spec at ``spec_path`` on ``scheduler`` (or a LocalCluster); the files written.

    ``kernel``: the batched flights' (None: ``KITE_ROS_KERNEL``, else ``auto``).
    """
    import matplotlib

    matplotlib.use("Agg")
    if workers is not None and workers < 1:
        raise EnsembleError(f"--workers must be at least 1, got {workers}")
    if scheduler is not None and workers is not None:
        raise EnsembleError("--workers sizes the embedded LocalCluster: it does not apply "
                            "with --scheduler")
    # The kernel before the spec, whose law names import the laws (kite_ros.control, about
    # 1 s of CPU), and the flights only after both: a kernel this machine cannot have is said
    # at once.
    kernel = kernel_name(kernel)
    try:
        spec = load_spec(spec_path)
    except SpecError as error:
        raise EnsembleError(str(error)) from None
    from kite_ros.ensemble.engine import connect, run
    from kite_ros.ensemble.report import write_outputs

    # Dask's own log lines would bury the one line an error gets.
    logging.getLogger("distributed").setLevel(logging.CRITICAL)
    if scheduler is None:
        result = run(spec, workers=workers, progress=progress, kernel=kernel)
    else:
        client = connect(scheduler, timeout=5.0, kernel=kernel)
        try:
            result = run(spec, client, progress=progress, kernel=kernel)
        finally:
            client.close()
    return write_outputs(result, out)
