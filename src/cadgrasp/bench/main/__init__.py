"""The paper's tables on our test scenes: ``cadgrasp bench main|ablation|runtime``.

``bench`` runs them (protocol, aggregation), ``views`` picks the scenes and renders their views, ``rows`` makes each
method's grasps, ``parts`` runs one scene's part (here or on an executor), ``report`` and ``output`` write the
tables, the histograms and the JSON.
"""
