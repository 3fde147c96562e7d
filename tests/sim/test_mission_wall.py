"""A robot walking into a wall: the world pushes back on its leg servos, the controller's load guard stops the
motion, and the phone receives the alarm over the IrDA link — all through the real parts."""

from bridge import phonelink
from phone_app.behaviour import Command
from sim.mission import Mission, MissionConfig
from world.arena import parse_arena_text

# the robot starts facing north with a wall right in front of it
ARENA = parse_arena_text("name: wallahead\n.....\n.WWW.\n..S..\n.....\n", "wallahead.txt")


def test_walking_into_a_wall_raises_load_and_the_phone_gets_the_alarm():
    mission = Mission(MissionConfig(arena=ARENA, agents=1, minutes=0.5, seed=5))
    robot = mission.robots[0]
    phone = robot.phone
    sent: list[Command] = []
    alarms: list[phonelink.Message] = []
    peak_load = [0]

    def always_forward(now_us: int) -> None:  # the phone insists on walking north, whatever it sees
        cmd = Command("forward", 20, "test")
        sent.append(cmd)
        phone._send_command(cmd)

    phone._decide = always_forward
    original = phone._on_controller

    def spy(now_us, msg):
        if msg.type == phonelink.MsgType.ALARM:
            alarms.append(msg)
        original(now_us, msg)

    phone._on_controller = spy
    original_tick = robot.tick

    def tick(now_us, others):
        original_tick(now_us, others)
        for sid in range(9, 19):  # legs
            load = robot.bus.servo(sid).present_load & 0x3FF
            peak_load[0] = max(peak_load[0], load)

    robot.tick = tick
    try:
        mission.run()
    finally:
        mission.close()
    assert sent, "the phone commanded walking"
    assert robot.body.counters.blocked_steps > 0, "the wall stopped the body"
    assert peak_load[0] >= robot.controller.guard.load_threshold, "the leg servos felt the wall"
    assert alarms, "the phone received the load guard's ALARM"
    assert phone.stats.alarms == len(alarms)
    servo_id, error_bits, load = phonelink.struct.unpack("<BBH", alarms[0].payload[:4])
    assert 9 <= servo_id <= 18
    # the robot never got through the wall: still south of the wall row's south face
    assert robot.body.pose[1] < ARENA.height_m - 2 * ARENA.cell_m
