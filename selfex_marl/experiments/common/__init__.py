"""The experiments' shared floor: the run store, statistics, the verdict, Table 2's rows, tables, figures, the paper's numbers and the wall measures; it imports no study."""
