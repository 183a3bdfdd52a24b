"""The PI-GCNN: causal CWT features, the gated network, the physics loss, training, export.

One purpose per module: ``features`` (signals -> model input, shared by training, offline
evaluation and the daemon), ``network`` (the torch module), ``loss``, ``train``, ``export``.
"""
