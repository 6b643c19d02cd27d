"""`oprl label --serve`: label pairs in a browser, one person or a crowd (see server.py).

* :mod:`.app`: the HTTP API (Starlette) over the labelling core
  (:class:`oprl_cli.interactive.hub.Hub`);
* :mod:`.media`: frame strips and summaries, rendered in memory;
* :mod:`.server`: options, the lock, uvicorn;
* :mod:`.remote`: a simulated annotator answering through the same HTTP API;
* ``static/``: the page (HTML, JS, CSS; package data, served by oprl itself, no CDN).

Needs the ``web`` extra (``pip install 'oprl[web]'``).
"""
