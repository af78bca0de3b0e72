# Read by colcon (colcon-defaults) when it runs in this directory: the interface package is
# nested in interfaces/, and colcon's crawl stops at the root package, so name both base paths.
build:
  base-paths: [".", "interfaces"]
test:
  base-paths: [".", "interfaces"]
list:
  base-paths: [".", "interfaces"]
graph:
  base-paths: [".", "interfaces"]
info:
  base-paths: [".", "interfaces"]
