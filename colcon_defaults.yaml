# `colcon build` from the repository root finds the root package and the nested interface package.
build:
  base-paths: [".", "interfaces"]
test:
  base-paths: [".", "interfaces"]
