# The recording demo: a stand-in trial runner and the bag recorder, composed in one process.
cell: demo
nodes:
  - executable: bag_recorder
  - executable: demo_campaign
    required: true
parameters: [demo.yaml]
