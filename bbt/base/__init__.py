"""The base layer: what is planned (:mod:`~bbt.base.problem`), how (:mod:`~bbt.base.method`),
the interfaces (:mod:`~bbt.base.protocols`), declared parameters
(:mod:`~bbt.base.params`), the plugin registries (:mod:`~bbt.base.registry`), termination
conditions (:mod:`~bbt.base.termination`), the errors (:mod:`~bbt.base.errors`) and
fast construction of frozen records (:mod:`~bbt.base.records`).

Nothing here imports the engine, the plugins or the applications.
"""
