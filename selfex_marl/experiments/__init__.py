"""What the paper's experiments do: one sub-package per study, on the shared ``common`` floor
(``docs/architecture.md``: the floor study by study, and how to add a study)."""
