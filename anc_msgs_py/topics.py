"""Topic names (relative, so namespaces and remapping work) and QoS profiles."""

MSG_TYPE = 'std_msgs/msg/Float64MultiArray'

TOPICS = {
    'y': 'plant/y',            # measured output y(k)
    'd': 'plant/d',            # disturbance-only output response (ground truth for analysis)
    'u_applied': 'plant/u',    # actuation the plant actually applied
    'x': 'plant/x',            # reference x(k): tachometer-like sine at the disturbance frequency
    'str_u': 'str/u',          # STR actuation
    'pdc_u': 'pdc/u',          # PDC actuation (controller output + dither)
    'pdc_c': 'pdc/c',          # PDC controller output without dither
    'pdc_d_hat': 'pdc/d_hat',  # PDC disturbance estimate d̂(k) = y(k) − P̂[u](k), in frames
    'dither': 'dither/delta',  # dither δ(k), possibly in frames ahead of time
    'model': 'identifier/model',  # identified plant model
    'tick_lateness': 'plant/tick_lateness_us',  # realtime host: tick k's wake-up − deadline (µs)
    'u_latency': 'plant/u_latency_us',          # realtime host: y(k) in hand → u(k) out (µs)
}

#: reliable, keep-last depth: deep enough that lockstep never drops, that a dither generator may
#: run a few frames ahead, and that a reader in another process descheduled for a moment (a
#: recorder on a loaded machine) still gets every sample repaired: 5 s at 2 kHz
SAMPLE_QOS_DEPTH = 10000
MODEL_QOS_DEPTH = 100


def sample_qos(durable: bool = False):
    """Reliable, keep-last(SAMPLE_QOS_DEPTH) QoS for per-sample streams: volatile, or with
    ``durable`` transient-local.

    The publishers of the sample streams are transient-local: a reader that matches late (a
    recorder the plant discovered a moment after the controller it started for) still gets every
    sample from k = 0 the writer's history holds (SAMPLE_QOS_DEPTH). A transient-local writer
    also serves volatile readers, so the controllers' readers stay volatile (a restarted
    controller is not handed a backlog of the run so far); the recorder reads transient-local."""
    from rclpy.qos import DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy

    return QoSProfile(depth=SAMPLE_QOS_DEPTH, reliability=ReliabilityPolicy.RELIABLE,
                      history=HistoryPolicy.KEEP_LAST,
                      durability=(DurabilityPolicy.TRANSIENT_LOCAL if durable
                                  else DurabilityPolicy.VOLATILE))


def model_qos():
    """Reliable keep-last QoS for plant-model coefficient messages."""
    from rclpy.qos import HistoryPolicy, QoSProfile, ReliabilityPolicy

    return QoSProfile(depth=MODEL_QOS_DEPTH, reliability=ReliabilityPolicy.RELIABLE,
                      history=HistoryPolicy.KEEP_LAST)
