# @package algo
# Fig. 3.4's batch: "updated once the collected trajectory has more than 200 time steps".
batch_steps: 200
