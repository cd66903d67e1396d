# Logging for commands that work in the current directory (generate, describe, evaluate,
# make-dataset): plain messages on stdout, no log file left behind.
version: 1
formatters:
  plain:
    format: '%(message)s'
handlers:
  console:
    class: logging.StreamHandler
    formatter: plain
    stream: ext://sys.stdout
root:
  level: INFO
  handlers: [console]
disable_existing_loggers: false
