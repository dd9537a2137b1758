# Alert rules for servod cells, on servod-exporter's metrics. Check with
#   promtool check rules deploy/prometheus/servod-alerts.yml
#   promtool test rules deploy/prometheus/servod-alerts.test.yml
# Every alert carries the cell's labels (cell, service); `up` is the scrape of the exporter
# itself (job "servod-exporter" in prometheus.yml).
groups:
  - name: servod
    rules:
      - alert: ServodDown
        # servod's Status stopped arriving (servod dead or hung), or the exporter is gone.
        expr: servod_status_fresh == 0 or on(instance) up{job="servod-exporter"} == 0
        for: 5s
        labels:
          severity: critical
        annotations:
          summary: "servod of cell {{ $labels.cell }} publishes no status"
          description: "No new Status on {{ $labels.service }} for more than 5 s (or the exporter at {{ $labels.instance }} is unreachable)."

      - alert: ServodNotServoing
        # Alive, but neither moving normally nor at the goal (stale frames, degenerate
        # geometry, saturated, stalled…) for half a minute.
        expr: sum by (cell, service) (servod_status{status=~"ok|converged"}) == 0 and on(cell, service) servod_status_fresh == 1
        for: 30s
        labels:
          severity: warning
        annotations:
          summary: "servod of cell {{ $labels.cell }} is not ok or converged"
          description: "The last command's status has been something other than ok or converged for more than 30 s."

      - alert: ServodOverruns
        # More than 1 cycle in 1000 woke a period late over the last minute.
        expr: rate(servod_overruns_total[1m]) > 0.001 * rate(servod_cycles_total[1m])
        for: 1m
        labels:
          severity: warning
        annotations:
          summary: "servod of cell {{ $labels.cell }} overruns its period"
          description: "{{ $value | humanize }} overruns per second over the last minute (above 0.1 % of the cycles)."

      - alert: ServodFrameAgeHigh
        # The frames servod steers by are old: the tracker is slow or starved.
        expr: histogram_quantile(0.99, sum by (cell, service, le) (rate(servod_frame_age_seconds_bucket[1m]))) > 0.1
        for: 1m
        labels:
          severity: warning
        annotations:
          summary: "frame age p99 of cell {{ $labels.cell }} above 100 ms"
          description: "The 99th percentile of the frame age over the last minute is {{ $value | humanizeDuration }}."

      - alert: RobotReflex
        # The robot aborted a motion with a reflex or limit error.
        expr: increase(servod_driver_reflexes_total[5m]) > 0
        labels:
          severity: critical
        annotations:
          summary: "the robot of cell {{ $labels.cell }} reported a reflex"
          description: "{{ $value | humanize }} reflex(es) in the last 5 minutes; see the robot driver's log."
