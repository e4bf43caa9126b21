# @package algo
# Fig. 3.3's batch: "updated once the collected trajectory has more than 250 time steps".
batch_steps: 250
