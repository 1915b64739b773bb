<?xml version="1.0" encoding="UTF-8"?>
<!-- Background traffic for merge_traffic.toml, driven by SUMO's own Krauss model:
     a platoon on the main road behind the interacting HV. -->
<routes>
    <vType id="background" vClass="passenger" length="5" sigma="0.5" color="150,150,150"/>
    <route id="main" edges="hv_in out"/>
    <flow id="main_road" type="background" route="main" begin="2" end="20" period="4"
          departPos="0" departSpeed="max" departLane="0"/>
</routes>
