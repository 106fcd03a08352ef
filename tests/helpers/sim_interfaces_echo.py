"""A tiny server of simulation_interfaces types in its own process, for tests/test_sim_interfaces.py:
``~/step_simulation`` answers OK with the steps it got, ``~/get_simulator_features`` a fixed set,
``~/simulate_steps`` (action) a feedback per step and a result, and it publishes one
SimulatorFeatures on ``features`` (latched) so the test can read the type hash off the graph."""

import sys

import rclpy
from rclpy.action import ActionServer
from rclpy.executors import ExternalShutdownException, SingleThreadedExecutor
from rclpy.node import Node
from rclpy.qos import DurabilityPolicy, QoSProfile, ReliabilityPolicy
from simulation_interfaces.action import SimulateSteps
from simulation_interfaces.msg import Result, SimulatorFeatures
from simulation_interfaces.srv import GetSimulatorFeatures, StepSimulation


def main() -> int:
    rclpy.init(args=sys.argv)
    node = Node("si_echo")
    features = SimulatorFeatures(features=[SimulatorFeatures.STEP_SIMULATION_SINGLE,
                                           SimulatorFeatures.STEP_SIMULATION_ACTION],
                                 spawn_formats=[], custom_info="echo server")

    def step(request, response):
        response.result = Result(result=Result.RESULT_OK, error_message=f"stepped {request.steps}")
        return response

    def get_features(_request, response):
        response.features = features
        return response

    def simulate(goal_handle):
        n = goal_handle.request.steps
        for i in range(n):
            goal_handle.publish_feedback(SimulateSteps.Feedback(completed_steps=i + 1, remaining_steps=n - i - 1))
        goal_handle.succeed()
        return SimulateSteps.Result(result=Result(result=Result.RESULT_OK, error_message=f"simulated {n}"))

    node.create_service(StepSimulation, "~/step_simulation", step)
    node.create_service(GetSimulatorFeatures, "~/get_simulator_features", get_features)
    ActionServer(node, SimulateSteps, "~/simulate_steps", simulate)
    latched = QoSProfile(depth=1, reliability=ReliabilityPolicy.RELIABLE, durability=DurabilityPolicy.TRANSIENT_LOCAL)
    node.create_publisher(SimulatorFeatures, "features", latched).publish(features)
    print("si_echo: ready", flush=True)
    executor = SingleThreadedExecutor()
    executor.add_node(node)
    try:
        executor.spin()
    except (KeyboardInterrupt, ExternalShutdownException):  # SIGINT in spin: rclpy's handler shuts the context
        pass
    finally:
        node.destroy_node()
        rclpy.try_shutdown()
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
