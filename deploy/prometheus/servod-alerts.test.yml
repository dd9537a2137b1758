# Unit tests of servod-alerts.yml: `promtool test rules servod-alerts.test.yml`.
rule_files:
  - servod-alerts.yml

evaluation_interval: 1s

tests:
  # servod dies at t = 3 s: fresh goes to 0; the alert is pending for 5 s, then fires.
  - interval: 1s
    input_series:
      - series: 'servod_status_fresh{cell="a",service="a/status",instance="h:9753",job="servod-exporter"}'
        values: "1 1 1 0 0 0 0 0 0 0 0 0"
      - series: 'up{instance="h:9753",job="servod-exporter"}'
        values: "1x11"
    alert_rule_test:
      - eval_time: 7s
        alertname: ServodDown
        exp_alerts: []
      - eval_time: 9s
        alertname: ServodDown
        exp_alerts:
          - exp_labels: {severity: critical, cell: a, service: a/status, instance: "h:9753", job: servod-exporter}
            exp_annotations:
              summary: "servod of cell a publishes no status"
              description: "No new Status on a/status for more than 5 s (or the exporter at h:9753 is unreachable)."

  # Stale frames for 40 s (status "stale"), servod alive: not servoing after 30 s.
  - interval: 1s
    input_series:
      - series: 'servod_status_fresh{cell="a",service="a/status"}'
        values: "1x40"
      - series: 'servod_status{cell="a",service="a/status",status="ok"}'
        values: "0x40"
      - series: 'servod_status{cell="a",service="a/status",status="converged"}'
        values: "0x40"
      - series: 'servod_status{cell="a",service="a/status",status="stale"}'
        values: "1x40"
    alert_rule_test:
      - eval_time: 20s
        alertname: ServodNotServoing
        exp_alerts: []
      - eval_time: 35s
        alertname: ServodNotServoing
        exp_alerts:
          - exp_labels: {severity: warning, cell: a, service: a/status}
            exp_annotations:
              summary: "servod of cell a is not ok or converged"
              description: "The last command's status has been something other than ok or converged for more than 30 s."

  # Converged the whole time: no alert.
  - interval: 1s
    input_series:
      - series: 'servod_status_fresh{cell="a",service="a/status"}'
        values: "1x40"
      - series: 'servod_status{cell="a",service="a/status",status="ok"}'
        values: "0x40"
      - series: 'servod_status{cell="a",service="a/status",status="converged"}'
        values: "1x40"
    alert_rule_test:
      - eval_time: 40s
        alertname: ServodNotServoing
        exp_alerts: []

  # 1000 cycles/s; 5 overruns/s (0.5 %) for 3 minutes, against 0.5/s (0.05 %) in another cell.
  - interval: 1s
    input_series:
      - series: 'servod_cycles_total{cell="a",service="a/status"}'
        values: "0+1000x180"
      - series: 'servod_overruns_total{cell="a",service="a/status"}'
        values: "0+5x180"
      - series: 'servod_cycles_total{cell="b",service="b/status"}'
        values: "0+1000x180"
      - series: 'servod_overruns_total{cell="b",service="b/status"}'
        values: "0+0.5x180"
    alert_rule_test:
      - eval_time: 170s
        alertname: ServodOverruns
        exp_alerts:
          - exp_labels: {severity: warning, cell: a, service: a/status}
            exp_annotations:
              summary: "servod of cell a overruns its period"
              description: "5 overruns per second over the last minute (above 0.1 % of the cycles)."

  # Frame ages: 1000 per second, all between 120 and 150 ms in cell a (p99 about 150 ms),
  # all between 60 and 80 ms in cell b.
  - interval: 1s
    input_series:
      - series: 'servod_frame_age_seconds_bucket{cell="a",service="a/status",le="0.08"}'
        values: "0x180"
      - series: 'servod_frame_age_seconds_bucket{cell="a",service="a/status",le="0.12"}'
        values: "0x180"
      - series: 'servod_frame_age_seconds_bucket{cell="a",service="a/status",le="0.15"}'
        values: "0+1000x180"
      - series: 'servod_frame_age_seconds_bucket{cell="a",service="a/status",le="+Inf"}'
        values: "0+1000x180"
      - series: 'servod_frame_age_seconds_bucket{cell="b",service="b/status",le="0.06"}'
        values: "0x180"
      - series: 'servod_frame_age_seconds_bucket{cell="b",service="b/status",le="0.08"}'
        values: "0+1000x180"
      - series: 'servod_frame_age_seconds_bucket{cell="b",service="b/status",le="0.12"}'
        values: "0+1000x180"
      - series: 'servod_frame_age_seconds_bucket{cell="b",service="b/status",le="0.15"}'
        values: "0+1000x180"
      - series: 'servod_frame_age_seconds_bucket{cell="b",service="b/status",le="+Inf"}'
        values: "0+1000x180"
    alert_rule_test:
      - eval_time: 170s
        alertname: ServodFrameAgeHigh
        exp_alerts:
          - exp_labels: {severity: warning, cell: a, service: a/status}
            exp_annotations:
              summary: "frame age p99 of cell a above 100 ms"
              description: "The 99th percentile of the frame age over the last minute is 149.7ms."

  # One reflex at t = 60 s.
  - interval: 10s
    input_series:
      - series: 'servod_driver_reflexes_total{cell="a",service="a/health"}'
        values: "0 0 0 0 0 0 1 1 1 1 1 1 1 1 1 1 1 1 1 1 1 1 1 1 1 1 1 1 1 1 1 1 1 1 1 1 1 1 1 1 1 1 1 1 1 1 1 1"
    alert_rule_test:
      - eval_time: 50s
        alertname: RobotReflex
        exp_alerts: []
      - eval_time: 90s
        alertname: RobotReflex
        exp_alerts:
          - exp_labels: {severity: critical, cell: a, service: a/health}
            exp_annotations:
              summary: "the robot of cell a reported a reflex"
              description: "1 reflex(es) in the last 5 minutes; see the robot driver's log."
      - eval_time: 470s
        alertname: RobotReflex
        exp_alerts: []
