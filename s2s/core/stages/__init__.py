"""One recipe per CLI stage: a documented config dataclass and a ``run()`` that reads top to bottom.
Stages talk to each other only through registry artifacts."""
