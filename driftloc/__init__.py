"""driftloc: localize passive underwater drifters from compass logs and ocean-current forecasts.

Pipeline (one module per step):

``roms`` (read a ROMS file into a :class:`~driftloc.layer.Layer`) ->
``cellmap`` (generalized cell mapping: a sparse Markov :class:`~driftloc.cellmap.Chain`) ->
``analysis`` (attractors, domains of attraction, boundary regions, absorption) ->
``model`` (versioned, checksummed artifact on disk) ->
``hmm`` (Viterbi and forward-backward over the chain for a compass log).
"""

__version__ = "0.1.0"
