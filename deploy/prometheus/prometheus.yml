# Example Prometheus configuration: scrape the servod-exporter of each cell host.
# Check with `promtool check config deploy/prometheus/prometheus.yml`. The job name is
# the one servod-alerts.yml's ServodDown rule watches.
global:
  scrape_interval: 5s
  evaluation_interval: 5s

rule_files:
  - servod-alerts.yml

scrape_configs:
  - job_name: servod-exporter
    static_configs:
      # One target per cell host; the exporter listens on 127.0.0.1:9753 unless its
      # configuration says otherwise (expose it through the host's own proxy or VPN).
      - targets: ["127.0.0.1:9753"]
