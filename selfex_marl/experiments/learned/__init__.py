"""The learned controller: its training (``train``, ``selfex train``) and its comparison with SelfEx (``compare``)."""
