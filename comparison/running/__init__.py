"""Running a study: the study file (`study`), its jobs run resumably (`runner`) on an executor (`executor`:
`LocalExecutor`; `ray_executor`: `RayExecutor`) in fresh worker processes (`worker`) under a compute
profile's limits (`limits`), a study's cost models (`calibration`), and the results file (`store`).
Below `comparison.reading`: nothing here reads a report."""
