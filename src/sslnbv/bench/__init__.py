"""The speed table (``sslnbv bench``): :mod:`~sslnbv.bench.measure` measures, against this
machine's GEMM rate (:mod:`~sslnbv.evaluation.timing`); :mod:`~sslnbv.bench.table` renders."""
