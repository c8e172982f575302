# Prometheus scraping the avatar server's /metrics (docs/server.md lists the metrics).
global:
  scrape_interval: 15s
scrape_configs:
  - job_name: avatar
    metrics_path: /metrics
    static_configs:
      - targets: ["avatar:8000"]
