"""Run the stages: the stage table of one asset (``stages``) and its run (``build``), many assets
(``batch``, ``worker``), with progress (``progress``, ``events``) and the kernel
warm-up (``warmup``). Nothing else in pipeline imports it."""
