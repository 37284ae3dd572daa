"""The application on top of every other layer: the ``fara-gym`` command line (``cli``;
also ``python -m fara_app``), the paper's reproduction (``reproduce``, ``figures``,
``report``) and the benchmark (``bench``). Nothing in ``fara_gym``, ``controllers`` or
``agents`` imports this package."""
