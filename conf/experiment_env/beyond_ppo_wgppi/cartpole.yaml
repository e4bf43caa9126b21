# @package algo
# Fig. 3.2's batch: "updated once the collected trajectory has more than 100 time steps".
batch_steps: 100
