"""The Celery task names and queues, defined once for the app, the tasks and the senders."""

#: the runs' queue, served by the workers
QUEUE = "lobench"
#: the reconciler's own queue, served by the scheduler process: never stuck behind thousands of runs
#: (nor are the cheap metrics tasks)
CONTROL_QUEUE = "lobench.control"

RUN_TASK = "lobench.run"
#: adds the metrics a later spec asks of a finished run (cheap: it reads the stored trajectory)
METRICS_TASK = "lobench.metrics"
RECONCILE_TASK = "lobench.reconcile"
#: puts a submission's runs on the runs' queue, in the scheduler's process rather than the API's
PUBLISH_TASK = "lobench.publish"
#: stores an accepted experiment's runs and publishes them (a spec above ``LOBENCH_STORE_INLINE_RUNS`` runs)
STORE_TASK = "lobench.store"
#: the tasks the scheduler's control queue carries; runs go to QUEUE
CONTROL_TASKS = (RECONCILE_TASK, METRICS_TASK, PUBLISH_TASK, STORE_TASK)
