<?xml version="1.0" encoding="UTF-8"?>
<!-- Traffic of traffic_flows.toml on networks/grid_flows (8 x 3 junctions, one lane per
     direction). SUMO's Krauss model drives every vehicle until a place of the scenario
     takes it: the "crossing" vehicles on columns C, E and G, north- and southbound,
     become deciding humans on their approach to row 1, where the AV drives east; the
     "background" vehicles on rows 0 and 2 (east- and westbound) never meet the AV.
     Arrivals are random (exponential headways, SUMO's seed), about 300 vehicles/h per
     crossing flow. -->
<routes>
    <vType id="crossing" vClass="passenger" length="5" accel="2.6" decel="4.5" sigma="0.5"
           maxSpeed="11" speedDev="0.1" color="220,30,30"/>
    <vType id="background" vClass="passenger" length="5" sigma="0.5" speedDev="0.1"
           color="150,150,150"/>
    <flow id="south_C" type="crossing" begin="0" end="60" period="exp(0.083)"
          from="C2C1" to="C1C0" departSpeed="desired" departLane="0"/>
    <flow id="north_C" type="crossing" begin="0" end="60" period="exp(0.083)"
          from="C0C1" to="C1C2" departSpeed="desired" departLane="0"/>
    <flow id="south_E" type="crossing" begin="0" end="60" period="exp(0.083)"
          from="E2E1" to="E1E0" departSpeed="desired" departLane="0"/>
    <flow id="north_E" type="crossing" begin="0" end="60" period="exp(0.083)"
          from="E0E1" to="E1E2" departSpeed="desired" departLane="0"/>
    <flow id="south_G" type="crossing" begin="0" end="60" period="exp(0.083)"
          from="G2G1" to="G1G0" departSpeed="desired" departLane="0"/>
    <flow id="north_G" type="crossing" begin="0" end="60" period="exp(0.083)"
          from="G0G1" to="G1G2" departSpeed="desired" departLane="0"/>
    <flow id="east_0" type="background" begin="0" end="60" period="exp(0.1)"
          from="A0B0" to="G0H0" departSpeed="desired" departLane="0"/>
    <flow id="west_0" type="background" begin="0" end="60" period="exp(0.1)"
          from="H0G0" to="B0A0" departSpeed="desired" departLane="0"/>
    <flow id="east_2" type="background" begin="0" end="60" period="exp(0.1)"
          from="A2B2" to="G2H2" departSpeed="desired" departLane="0"/>
    <flow id="west_2" type="background" begin="0" end="60" period="exp(0.1)"
          from="H2G2" to="B2A2" departSpeed="desired" departLane="0"/>
</routes>
