"""Run the stages: one asset (``build``), many (``batch``, ``worker``), with progress (``progress``,
``stage_progress``, ``events``) and the kernel warm-up (``warmup``). Nothing else imports it."""
