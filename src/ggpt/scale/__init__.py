"""Scaling with the number of views: ``ggpt bench scale`` (``bench``, ``plot``), per-stage peak memory
(``memory``), and fabricated N-view inputs with the refiners' memory measurement (``fabricate``, ``refiners``)."""
