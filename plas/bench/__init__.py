"""The benchmark (`python -m plas.bench`, `plas-bench`): a leaf that nothing in the project imports.

    __main__       argument parsing, the header line, the sections in order, the JSON file
    trainers       the trainers measured, built through plas.algo from the config dataclasses; the plain loops
    training       the train, bounds, denormals and long sections
    batched        K policies on one CVAE, batched against one after another
    evaluation     the batched Evaluator against one episode after another
    loading        a 2M-transition file through the runner's loading, in a fresh process (`load_child`)
    d3rlpy_client  d3rlpy in its own virtual environment, driven over a pipe (`d3rlpy_driver`, run by path)
"""
