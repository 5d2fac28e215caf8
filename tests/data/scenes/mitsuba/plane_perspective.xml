<scene version="3.0.0">
    <!-- a camera at height 2 looking straight down at a large plane: tan(theta_i) = tan(fov/2) |(cx, cy)| -->
    <bsdf type="roughconductor" id="ground">
        <float name="alpha" value="0.3"/>
        <string name="material" value="none"/>
    </bsdf>
    <sensor type="perspective">
        <transform name="to_world">
            <lookat origin="0, 0, 2" target="0, 0, 0" up="0, 1, 0"/>
        </transform>
        <float name="fov" value="60"/>
        <film type="hdrfilm">
            <integer name="width" value="64"/>
            <integer name="height" value="64"/>
        </film>
    </sensor>
    <shape type="rectangle">
        <transform name="to_world">
            <scale value="10"/>
        </transform>
        <ref id="ground"/>
    </shape>
</scene>
